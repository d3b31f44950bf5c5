"""`robot-phm opcua-user`: the OPC UA server's users."""

from __future__ import annotations

import sys


def _cmd_opcua_user(args) -> int:
    import getpass

    from ..servers.opcua import add_user

    if args.password_stdin:
        password = sys.stdin.readline().rstrip("\n")
    else:
        password = getpass.getpass(f"password for {args.name}: ")
        if password != getpass.getpass("again: "):
            raise ValueError("the two passwords differ")
    add_user(args.users_file, args.name, password)
    print(f"{args.users_file}: user {args.name} added (PBKDF2-SHA256 hash, file mode 0600)")
    return 0


def register(sub) -> None:
    p = sub.add_parser("opcua-user", help="add a user to the OPC UA server's users file")
    p.add_argument("users_file", help="robot_phm.opcua_users YAML (created if missing)")
    p.add_argument("name")
    p.add_argument("--password-stdin", action="store_true",
                   help="read the password from stdin (scripts) instead of asking twice")
    p.set_defaults(func=_cmd_opcua_user)
