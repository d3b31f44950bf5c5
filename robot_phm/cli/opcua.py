"""`robot-phm opcua-user / opcua-trust`: the OPC UA server's users and trusted client
applications."""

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


def _cmd_opcua_trust(args) -> int:
    from pathlib import Path

    from ..servers.opcua_trust import TrustList, describe

    if not args.certificate and not Path(args.pki).is_dir():
        raise ValueError(f"{args.pki}: no such PKI folder (the server makes it at its first "
                         "start, beside its certificate unless pki_dir says otherwise)")
    trust = TrustList(args.pki)
    if args.revoke:
        cert = trust.find(args.revoke)
        print(f"revoking {describe(cert)}")
        print(f"revoked: {trust.revoke(cert)} (sessions of that client are refused from now on)")
    if args.certificate:
        cert = trust.find(args.certificate)
        print(f"trusting {describe(cert)}")
        print(f"trusted: {trust.trust(cert)} (its next session is accepted)")
    if args.list or not (args.revoke or args.certificate):
        entries = trust.entries()
        if not entries:
            print(f"{trust.folder}: no certificates yet (a refused client's lands in "
                  "rejected/certs)")
        for e in entries:
            if "problem" in e:
                print(f"{e['folder']:8} {e['file']}: {e['problem']}")
                continue
            print(f"{e['folder']:8} {e['subject']} [SHA-1 {e['thumbprint']}, SHA-256 "
                  f"{e['sha256']}] valid {e['not_before']} to {e['not_after']}, "
                  f"{', '.join(e['uris']) or 'no application URI'}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("opcua-user", help="add a user to the OPC UA server's users file")
    p.add_argument("users_file", help="robot_phm.opcua_users YAML (created if missing)")
    p.add_argument("name")
    p.add_argument("--password-stdin", action="store_true",
                   help="read the password from stdin (scripts) instead of asking twice")
    p.set_defaults(func=_cmd_opcua_user)
    p = sub.add_parser("opcua-trust", help="trust, list or revoke the OPC UA server's client "
                                           "applications (its PKI folder)")
    p.add_argument("pki", help="the server's PKI folder (default: pki beside its certificate, "
                               "e.g. out/opcua/pki)")
    p.add_argument("certificate", nargs="?",
                   help="a client certificate to trust: a file (e.g. from rejected/certs), "
                        "its full SHA-1 or SHA-256 thumbprint, or 16+ hex digits of one that "
                        "match only it")
    p.add_argument("--list", action="store_true", help="list trusted, rejected and revoked ones")
    p.add_argument("--revoke", metavar="CERT", help="revoke a trusted certificate (file or "
                                                    "thumbprint, as CERT)")
    p.set_defaults(func=_cmd_opcua_trust)
