"""Where a process finds its identity, and how the identity goes into its zenoh session.

``python -m deploy.credentials SCENARIO [--out DIR]`` writes one folder per process
(``DIR/<identity>/``: ``identity.toml`` with the zenoh username and password, and the
process's TLS certificate, key and the run's CA). A process looks for its own folder, in
this order:

1. ``--credentials DIR`` (every shell's zenoh flags),
2. the ``MTT_CREDENTIALS`` environment variable,
3. the default place, ``$XDG_CONFIG_HOME/mtt/<game>/`` (``~/.config/mtt/<game>/``), which
   is also where ``deploy.credentials`` writes when given no ``--out``.

``DIR`` may be the whole credentials folder (the process picks ``DIR/<identity>/``) or
one process's own folder, as copied to another host. A folder named by 1 or 2 must hold
the identity (else one line, exit 2); the default place is used when it exists. With
``--insecure`` no identity is loaded at all (for a router started ``--insecure``).

The identity becomes zenoh settings: ``transport/auth/usrpwd`` (user, password: zenoh's
challenge-response user/password authentication; the router's ACL subject is the
username) and ``transport/link/tls`` (mutual TLS on ``tls/...`` links: this process's
certificate, signed by the run's CA, common name = the identity's name).
"""

from __future__ import annotations

import json
import os
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

from protocol.errors import MttError
from protocol.rights import identity_name

if TYPE_CHECKING:
    from protocol.bus import ZenohOptions

ENV = "MTT_CREDENTIALS"
IDENTITY_FILE = "identity.toml"


class CredentialsError(MttError):
    """A credentials folder that is missing, incomplete or for another process."""

    def __init__(self, where: Path | str, what: str) -> None:
        super().__init__(f"credentials {where}: {what}")
        self.where = str(where)
        self.what = what


def default_dir(game: str) -> Path:
    """``$XDG_CONFIG_HOME/mtt/<game>/`` (``~/.config/mtt/<game>/`` when XDG_CONFIG_HOME is unset)."""
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "mtt" / game


@dataclass(frozen=True)
class Source:
    """Which credentials folder a process uses, and how it was chosen."""

    folder: Path
    explicit: bool  # named by --credentials or MTT_CREDENTIALS: it must hold the identity


def find(flag: str | None, game: str, insecure: bool = False) -> Source | None:
    """The credentials folder to use (None: connect without an identity)."""
    if insecure:
        return None
    if flag:
        return Source(Path(flag), True)
    env = os.environ.get(ENV)
    if env:
        return Source(Path(env), True)
    d = default_dir(game)
    return Source(d, False) if d.is_dir() else None


@dataclass(frozen=True)
class Identity:
    """One process's credentials, paths made absolute."""

    name: str
    user: str
    password: str
    certificate: Path
    private_key: Path
    ca: Path
    folder: Path

    def zenoh_cfg(self) -> tuple[tuple[str, str], ...]:
        """``--cfg``-style (key, JSON5 value) settings that present this identity."""
        return (("transport/auth/usrpwd/user", json.dumps(self.user)),
                ("transport/auth/usrpwd/password", json.dumps(self.password)),
                ("transport/link/tls/root_ca_certificate", json.dumps(str(self.ca))),
                ("transport/link/tls/enable_mtls", "true"),
                ("transport/link/tls/connect_certificate", json.dumps(str(self.certificate))),
                ("transport/link/tls/connect_private_key", json.dumps(str(self.private_key))))


def load(folder: Path, name: str) -> Identity:
    """Read identity ``name`` from a credentials folder (the whole one, or that identity's own)."""
    for d in (folder / name, folder):
        f = d / IDENTITY_FILE
        if f.is_file():
            break
    else:
        if not folder.is_dir():
            raise CredentialsError(folder, "no such folder (make one with: python -m deploy.credentials SCENARIO "
                                           f"--out {folder})")
        raise CredentialsError(folder, f"no identity for {name!r} here (expected {folder / name / IDENTITY_FILE})")
    try:
        doc = tomllib.loads(f.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise CredentialsError(f, f"cannot read it: {exc}") from None
    try:
        got, user, password = str(doc["name"]), str(doc["user"]), str(doc["password"])
        files = {k: (d / str(doc[k])).resolve() for k in ("certificate", "private_key", "ca")}
    except KeyError as exc:
        raise CredentialsError(f, f"missing field {exc.args[0]!r}") from None
    if got != name:
        raise CredentialsError(f, f"this is the identity of {got!r}, not of {name!r}")
    for k, p in files.items():
        if not p.is_file():
            raise CredentialsError(f, f"{k} {p}: no such file")
    return Identity(name=got, user=user, password=password, certificate=files["certificate"],
                    private_key=files["private_key"], ca=files["ca"], folder=d.resolve())


def with_identity(opts: ZenohOptions, process: str) -> ZenohOptions:
    """``opts`` plus the settings that present ``process``'s identity (unchanged without credentials).

    A default-place folder that has no identity for this process is skipped (the router
    decides whether a session without one may join); a named folder must have it.
    """
    if opts.credentials is None:
        return opts
    src = Source(Path(opts.credentials), opts.credentials_explicit)
    name = identity_name(process)
    if not src.explicit and not (src.folder / name / IDENTITY_FILE).is_file():
        return opts
    ident = load(src.folder, name)
    return replace(opts, cfg=ident.zenoh_cfg() + opts.cfg)  # the user's own --cfg still wins
