"""A throw-away PostgreSQL server: initdb and pg_ctl on a temporary folder, loopback only.

For the tests, `robot-phm bench history` and the fleet demo; a plant runs its own server.
initdb refuses to run as root (CI runs as root): the server then runs as `nobody` through
setpriv. Logins use SCRAM passwords from a password file (PGPASSFILE), as on a plant.
"""

from __future__ import annotations

import os
import pwd
import shutil
import socket
import subprocess
import tempfile
from pathlib import Path

ADMIN = "phm_admin"
BINARIES = ("initdb", "pg_ctl", "postgres")


def _server_binaries() -> dict[str, str]:
    found = {name: shutil.which(name) for name in BINARIES}
    for folder in sorted(Path("/usr/lib/postgresql").glob("*/bin"), reverse=True):
        for name in BINARIES:
            if found[name] is None and (folder / name).exists():
                found[name] = str(folder / name)
    missing = [name for name, path in found.items() if path is None]
    if missing:
        raise ServerMissing(f"PostgreSQL server binaries not found ({', '.join(missing)}): "
                            "install the Debian package postgresql (or postgresql-15)")
    return found


class ServerMissing(RuntimeError):
    """This machine cannot run a PostgreSQL server (the message says what to install)."""


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


class LocalPostgres:
    """One throw-away cluster: start(), stop(); roles and databases made by the admin.

    Use as a context manager, or call close(): the server is stopped and its folder deleted."""

    def __init__(self, *, tls: tuple | None = None):
        """tls: (certificate, key) PEM files: the server then speaks TLS only (ssl = on; a
        connection without TLS is rejected by pg_hba)."""
        self.tls = tls
        self.bin = _server_binaries()
        self.running = False
        self.root = Path(tempfile.mkdtemp(prefix="robot_phm_pg_"))
        try:
            self._create()
        except BaseException:
            self.close()
            raise

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _create(self) -> None:
        self.data = self.root / "data"
        self.port = free_port()
        self.as_user: list[str] = []
        if os.geteuid() == 0:
            setpriv = shutil.which("setpriv")
            if setpriv is None:
                raise ServerMissing("running as root, initdb needs setpriv (Debian package "
                                    "util-linux) to run the server as nobody")
            nobody = pwd.getpwnam("nobody")
            self.as_user = [setpriv, f"--reuid={nobody.pw_uid}", f"--regid={nobody.pw_gid}",
                            "--clear-groups"]
            self.owner = (nobody.pw_uid, nobody.pw_gid)
            os.chown(self.root, *self.owner)
        self.root.chmod(0o755)
        self.passfile = self.root / "client" / "pgpass"
        self.passfile.parent.mkdir()
        self.passwords: dict[str, str] = {ADMIN: os.urandom(12).hex()}
        pwfile = self.root / "admin.pw"
        pwfile.write_text(self.passwords[ADMIN] + "\n")
        if self.as_user:
            os.chown(pwfile, *self.owner)
        pwfile.chmod(0o600)
        self._run([self.bin["initdb"], "-D", str(self.data), "-U", ADMIN, "--pwfile", str(pwfile),
                   "--auth=scram-sha-256", "-E", "UTF8", "--no-locale"])
        pwfile.unlink()
        with open(self.data / "postgresql.conf", "a") as conf:
            conf.write(f"listen_addresses = '127.0.0.1'\nport = {self.port}\n"
                       f"unix_socket_directories = '{self.root}'\nfsync = on\n"
                       "max_connections = 60\nshared_buffers = 16MB\n")
            if self.tls:
                conf.write("ssl = on\nssl_cert_file = 'server.crt'\nssl_key_file = "
                           "'server.key'\nssl_min_protocol_version = 'TLSv1.2'\n")
        if self.tls:
            for source, name in zip(self.tls, ("server.crt", "server.key")):
                target = self.data / name
                shutil.copyfile(source, target)
                if self.as_user:
                    os.chown(target, *self.owner)
                target.chmod(0o600)
            (self.data / "pg_hba.conf").write_text(
                "local all all scram-sha-256\n"
                "hostnossl all all 0.0.0.0/0 reject\n"
                "hostssl all all 127.0.0.1/32 scram-sha-256\n")
        self._write_passfile()
        self.start()

    def _run(self, args, timeout=120):
        result = subprocess.run(self.as_user + args, capture_output=True, text=True,
                                timeout=timeout, cwd=self.root)
        if result.returncode:
            raise RuntimeError(f"{' '.join(args[:2])} failed: {result.stderr or result.stdout}")
        return result

    def _write_passfile(self) -> None:
        lines = [f"127.0.0.1:{self.port}:*:{user}:{password}"
                 for user, password in self.passwords.items()]
        self.passfile.write_text("\n".join(lines) + "\n")
        self.passfile.chmod(0o600)

    def env(self) -> dict[str, str]:
        """The environment a client needs: the password file, nothing on a command line."""
        return {**os.environ, "PGPASSFILE": str(self.passfile), "PGCONNECT_TIMEOUT": "5"}

    def url(self, database: str = "postgres", user: str = ADMIN) -> str:
        return f"postgresql://{user}@127.0.0.1:{self.port}/{database}"

    def start(self) -> None:
        self._run([self.bin["pg_ctl"], "-D", str(self.data), "-l", str(self.root / "log"),
                   "-w", "-t", "60", "start"])
        self.running = True

    def stop(self, mode: str = "fast") -> None:
        self._run([self.bin["pg_ctl"], "-D", str(self.data), "-m", mode, "-w", "-t", "60", "stop"])
        self.running = False

    def sql(self, statement: str, database: str = "postgres", args=()) -> list[tuple]:
        import psycopg

        with psycopg.connect(self.url(database), autocommit=True, password=self.passwords[ADMIN],
                             connect_timeout=10) as conn:
            cur = conn.execute(statement, args or None)
            return cur.fetchall() if cur.description else []

    def database(self, name: str) -> str:
        """Create an empty database owned by the admin; return its admin URL."""
        self.sql(f'CREATE DATABASE "{name}"')
        return self.url(name)

    def role(self, name: str) -> str:
        """Create a login role with a random password (written to the password file)."""
        self.passwords[name] = os.urandom(12).hex()
        self.sql(f'CREATE ROLE "{name}" LOGIN PASSWORD \'{self.passwords[name]}\'')
        self._write_passfile()
        return name

    def close(self) -> None:
        if self.running:
            try:
                self.stop("immediate")
            except (RuntimeError, subprocess.TimeoutExpired):
                pass
        shutil.rmtree(self.root, ignore_errors=True)
