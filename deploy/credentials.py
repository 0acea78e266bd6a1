"""``python -m deploy.credentials SCENARIO [--out DIR]``: a game's identities, router config and ACL.

Writes, for every process the scenario can have (sim, fusion, the viz observer, each
sensor, each UAV's bridge) and for each router, one folder ``DIR/<identity>/`` holding
``identity.toml`` (its zenoh username and a random password) and a TLS certificate
(common name = the identity) signed by a CA made for this set alone; the CA's private
key is thrown away once every certificate is signed, so nobody can add an identity
later: make a new set instead. Each router's folder also holds ``router.json5``: its
zenoh config with user/password authentication (``transport/auth/usrpwd``, the
dictionary ``users.txt``), mutual TLS for links to other hosts, and an access-control
list, deny by default, that allows each identity exactly the rights the game gives its
role (``protocol/rights.py``: sensor i publishes only its own ``sensor/<i>/...`` keys, its
ack and its liveliness token, and cannot subscribe to ``world/truth``; ...). ``DIR/README.txt``
lists every identity and its rights.

Without ``--out`` the set goes to ``$XDG_CONFIG_HOME/mtt/<game>/``, where every process
looks by default: then ``python -m deploy.router -c DIR/router/router.json5`` and
``python -m agents.sensor --id 3`` need no other flag. ``deploy.launch`` makes a set per
run by itself. Across hosts, name each host's router and its addresses
(``--router hostA=10.0.0.1 --router hostB=10.0.0.2``), make the set on one host and copy
each host's routers and processes folders there (DIR/ca.pem and the folders: no secret
is shared between two folders, except that every router folder holds the dictionary).
"""

from __future__ import annotations

import argparse
import datetime
import ipaddress
import json
import os
import secrets
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from protocol import cli, keys
from protocol import scenario as scen
from protocol.errors import MttError
from protocol.identity import IDENTITY_FILE, default_dir
from protocol.rights import Rights, game_processes, identity_name, rights

MANIFEST = "MANIFEST.json"
LOCAL_ENDPOINT = keys.DEFAULT_ROUTER  # where a router listens for its own host's processes
TLS_PORT = 7448                      # where it listens for other hosts (mutual TLS)
ROUTER_FILE = "router.json5"
USERS_FILE = "users.txt"


class CredentialsSetupError(MttError):
    """A bad --router or --out."""

    def __init__(self, flag: str, value: str, what: str) -> None:
        super().__init__(f"{flag} {value!r}: {what}")
        self.flag = flag
        self.value = value


@dataclass(frozen=True)
class RouterSpec:
    """A router of the game: its identity name and the addresses other hosts reach it at."""

    name: str
    hosts: tuple[str, ...] = ()


def parse_router(text: str) -> RouterSpec:
    """``hostA=10.0.0.1,hostA.lan`` -> RouterSpec("hostA", ("10.0.0.1", "hostA.lan"))."""
    name, _, hosts = text.partition("=")
    if not name or not all(c.isalnum() or c in "-_." for c in name) or name in ("sim", "fusion", "viz") \
            or name.startswith(("sensor-", "bridge-")):
        raise CredentialsSetupError("--router", text, "expected NAME[=HOST,...] with a NAME that is no process's")
    hs = tuple(h for h in hosts.split(",") if h) if hosts else ()
    for h in hs:
        if not all(c.isalnum() or c in "-_.:" for c in h):
            raise CredentialsSetupError("--router", text, f"bad host {h!r}")
    return RouterSpec(name, hs)


# --------------------------------------------------------------------------- certificates
def _pem_key(k: ec.EllipticCurvePrivateKey) -> bytes:
    return k.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                           serialization.NoEncryption())


def _san(host: str) -> x509.GeneralName:
    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        return x509.DNSName(host)


class CA:
    """A certificate authority that lives only while a set is made (ECDSA P-256)."""

    def __init__(self, label: str, days: int) -> None:
        self.key = ec.generate_private_key(ec.SECP256R1())
        self.now = datetime.datetime.now(datetime.UTC)
        self.days = days
        name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, label)])
        self.cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name)
                     .public_key(self.key.public_key()).serial_number(x509.random_serial_number())
                     .not_valid_before(self.now - datetime.timedelta(minutes=5))
                     .not_valid_after(self.now + datetime.timedelta(days=days))
                     .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
                     .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                                  content_commitment=False, key_encipherment=False,
                                                  data_encipherment=False, key_agreement=False,
                                                  encipher_only=False, decipher_only=False), critical=True)
                     .sign(self.key, hashes.SHA256()))

    def pem(self) -> bytes:
        return self.cert.public_bytes(serialization.Encoding.PEM)

    def issue(self, common_name: str, server: bool, hosts: tuple[str, ...] = ()) -> tuple[bytes, bytes]:
        """(certificate PEM, key PEM) for ``common_name``; only routers get server authentication."""
        k = ec.generate_private_key(ec.SECP256R1())
        usages = [ExtendedKeyUsageOID.CLIENT_AUTH] + ([ExtendedKeyUsageOID.SERVER_AUTH] if server else [])
        alt = [x509.DNSName(common_name)] + [_san(h) for h in hosts]
        cert = (x509.CertificateBuilder()
                .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)]))
                .issuer_name(self.cert.subject).public_key(k.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(self.now - datetime.timedelta(minutes=5))
                .not_valid_after(self.now + datetime.timedelta(days=self.days))
                .add_extension(x509.SubjectAlternativeName(alt), critical=False)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.ExtendedKeyUsage(usages), critical=False)
                .sign(self.key, hashes.SHA256()))
        return cert.public_bytes(serialization.Encoding.PEM), _pem_key(k)


# --------------------------------------------------------------------------- ACL
_ALL_MESSAGES = ["put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
                 "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"]


def _rules_for(name: str, r: Rights, game: str) -> list[dict[str, Any]]:
    """Zenoh ACL rules (allow) that give identity ``name`` the rights ``r``; what each needs was measured.

    A put needs ``put`` in from the publisher and out to each subscriber; a subscription
    ``declare_subscriber`` in; a liveliness token ``liveliness_token`` in from its owner and
    out to each watcher, who needs ``declare_liveliness_subscriber`` in (its history needs
    nothing more); a query ``query`` in from the querier and out to the queryable, whose
    ``declare_queryable`` and ``reply`` come in, the reply going out to the querier.
    """
    def ke(exprs: tuple[str, ...]) -> list[str]:
        return [keys.absolute(game, e) for e in exprs]

    out: list[dict[str, Any]] = []

    def add(what: str, flow: str, messages: list[str], exprs: tuple[str, ...]) -> None:
        if exprs:
            out.append({"id": f"{name}: {what}", "permission": "allow", "flows": [flow], "messages": messages,
                        "key_exprs": ke(exprs)})

    add("publishes", "ingress", ["put"], r.publish)
    add("subscribes", "ingress", ["declare_subscriber"], r.subscribe)
    add("receives", "egress", ["put"], r.subscribe)
    add("declares its liveliness token", "ingress", ["liveliness_token"], r.tokens)
    add("watches liveliness", "ingress", ["declare_liveliness_subscriber"], r.watch)
    add("sees liveliness tokens", "egress", ["liveliness_token"], r.watch)
    add("queries", "ingress", ["query"], r.query)
    add("receives replies", "egress", ["reply"], r.query)
    add("serves", "ingress", ["declare_queryable", "reply"], r.serve)
    add("receives queries", "egress", ["query"], r.serve)
    return out


def make_acl(game: str, processes: list[str], routers: list[str], world: str = "sim") -> dict[str, Any]:
    """The router's ``access_control`` section: deny by default, each identity its role's rights."""
    rules: list[dict[str, Any]] = [
        # a declared publisher only sends once it knows of a matching subscriber: every
        # identity may learn which subscriptions exist (routing information, not data)
        {"id": "everyone: learns subscriptions", "permission": "allow", "flows": ["egress"],
         "messages": ["declare_subscriber"], "key_exprs": [keys.absolute(game, "**")]},
        # another host's router carries its own processes' traffic, each checked by that router's ACL
        {"id": "routers: carry the game", "permission": "allow", "flows": ["ingress", "egress"],
         "messages": list(_ALL_MESSAGES), "key_exprs": [keys.absolute(game, "**")]},
    ]
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for p in processes:
        name = identity_name(p)
        own = _rules_for(name, rights(p, world), game)
        rules += own
        subjects.append({"id": name, "usernames": [name]})
        policies.append({"id": name, "rules": ["everyone: learns subscriptions"] + [r["id"] for r in own],
                         "subjects": [name]})
    if routers:
        # routers are known by their certificate: a router-to-router link is always mutual TLS, and the
        # side that opened it presents no username to the other
        subjects.append({"id": "routers", "cert_common_names": list(routers)})
        policies.append({"id": "routers", "rules": ["routers: carry the game"], "subjects": ["routers"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def acl_json5(acl: dict[str, Any], indent: str = "") -> str:
    """The ACL as JSON5 text with one rule, subject or policy per line."""
    i1, i2 = indent + "  ", indent + "    "
    lines = ["{", f'{i1}enabled: {json.dumps(acl["enabled"])},',
             f'{i1}default_permission: {json.dumps(acl["default_permission"])},']
    for section in ("rules", "subjects", "policies"):
        lines.append(f"{i1}{section}: [")
        lines += [f"{i2}{json.dumps(item)}," for item in acl[section]]
        lines.append(f"{i1}],")
    lines.append(indent + "}")
    return "\n".join(lines)


def describe(game: str, processes: list[str], world: str = "sim") -> list[str]:
    """Human-readable rights, one block per identity (README.txt)."""
    lines = []
    for p in processes:
        r = rights(p, world)
        lines.append(f"{identity_name(p)}  (process {p})")
        for what, exprs in (("publishes", r.publish), ("subscribes to", r.subscribe), ("liveliness token", r.tokens),
                            ("watches liveliness", r.watch), ("queries", r.query), ("serves", r.serve)):
            if exprs:
                lines.append(f"    {what + ':':20s}" + ", ".join(keys.absolute(game, e) for e in exprs))
    return lines


# --------------------------------------------------------------------------- files
def _write(path: Path, data: bytes | str, secret: bool = False) -> None:
    path.write_bytes(data.encode() if isinstance(data, str) else data)
    os.chmod(path, 0o600 if secret else 0o644)


def _toml_str(s: str) -> str:
    return json.dumps(s)  # a JSON string is a valid TOML basic string for what we write


def router_config_text(spec: RouterSpec, game: str, password: str, acl: dict[str, Any], made: str) -> str:
    """A router's zenoh config (JSON5) with comments; paths are relative to its folder."""
    listen = [LOCAL_ENDPOINT] + [f"tls/{h if ':' not in h else '[' + h + ']'}:{TLS_PORT}" for h in spec.hosts]
    acl_text = acl_json5(acl, indent="  ")
    return f"""// Zenoh router {spec.name!r} of game {game!r}, made by python -m deploy.credentials on {made}.
// Start it with:  python -m deploy.router -c {ROUTER_FILE}   (from anywhere: deploy.router reads the
// file paths below relative to this file's folder; --listen / --connect override the endpoints).
{{
  mode: "router",
  // {LOCAL_ENDPOINT}: this host's processes (user/password); tls/...:{TLS_PORT}: other hosts (mutual TLS)
  listen: {{ endpoints: {json.dumps(listen)} }},
  // connect: {{ endpoints: ["tls/<other host>:{TLS_PORT}"] }},   // another host's router
  scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: true }} }},
  transport: {{
    link: {{
      tx: {{ lease: 1000, keep_alive: 4 }},
      // mutual TLS: both ends present a certificate signed by this set's CA (ca.pem); a router's
      // certificate names its hosts, a process's certificate cannot act as a server
      tls: {{
        root_ca_certificate: "ca.pem",
        listen_certificate: "cert.pem",
        listen_private_key: "key.pem",
        enable_mtls: true,
        connect_certificate: "cert.pem",
        connect_private_key: "key.pem",
      }},
    }},
    auth: {{
      // every session must prove a user/password of {USERS_FILE} (zenoh's challenge-response,
      // the password never crosses the link); user/password below are this router's own,
      // for the links it opens to other routers
      usrpwd: {{ user: {json.dumps(spec.name)}, password: {json.dumps(password)}, dictionary_file: "{USERS_FILE}" }},
    }},
  }},
  // deny by default; each identity (zenoh username = folder name) gets its role's rights only
  // (see README.txt beside this folder for the same rules in words)
  access_control: {acl_text},
}}
"""


ROUTER_PATH_KEYS = ("transport/auth/usrpwd/dictionary_file", "transport/link/tls/root_ca_certificate",
                    "transport/link/tls/listen_certificate", "transport/link/tls/listen_private_key",
                    "transport/link/tls/connect_certificate", "transport/link/tls/connect_private_key")


def anchored_paths(config_file: str) -> tuple[tuple[str, str], ...]:
    """``--cfg``-style settings that make a config file's relative file paths relative to its folder."""
    import zenoh  # noqa: PLC0415 - lazy: only a router shell that reads a config file needs zenoh here

    conf = zenoh.Config.from_file(config_file)
    base = Path(config_file).resolve().parent
    out = []
    for k in ROUTER_PATH_KEYS:
        try:
            v = json.loads(conf.get_json(k))
        except Exception:  # absent key
            continue
        if isinstance(v, str) and v and not Path(v).is_absolute():
            out.append((k, json.dumps(str(base / v))))
    return tuple(out)


@dataclass(frozen=True)
class CredentialSet:
    """What :func:`generate` wrote."""

    folder: Path
    game: str
    processes: tuple[str, ...]
    routers: tuple[str, ...]

    def router_config(self, name: str | None = None) -> Path:
        return self.folder / (name or self.routers[0]) / ROUTER_FILE


def generate(scenario_path: str, out: Path, game: str = keys.DEFAULT_GAME,
             routers: tuple[RouterSpec, ...] = (RouterSpec("router"),), days: int = 30,
             world: str = "sim") -> CredentialSet:
    """Make a new set of identities, certificates, router configs and the ACL in ``out``
    (``world``: the rights of a game with that world, protocol.rights)."""
    sc = scen.load(scenario_path)
    keys.check_game(game)
    names = [r.name for r in routers]
    if len(set(names)) != len(names) or not names:
        raise CredentialsSetupError("--router", ",".join(names), "expected distinct router names")
    # a bridge identity for every sensor: a UGV may drive through ArduRover (deploy.launch --ugv-link mavlink)
    processes = game_processes([s.id for s in sc.sensors], [s.id for s in sc.sensors], world)
    idents = [identity_name(p) for p in processes]
    out.mkdir(parents=True, exist_ok=True)
    os.chmod(out, 0o700)
    old = out / MANIFEST
    if old.is_file():  # a previous set here: its folders go (new CA, new passwords)
        try:
            for n in json.loads(old.read_text()).get("identities", []):
                if (out / n).is_dir() and "/" not in n and n not in ("", ".", ".."):
                    shutil.rmtree(out / n)
        except (OSError, ValueError):
            pass
    made = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    ca = CA(f"mtt {game} {sc.name} CA {made}", days)
    ca_pem = ca.pem()
    _write(out / "ca.pem", ca_pem)
    passwords = {n: secrets.token_urlsafe(24) for n in idents + names}
    users = "".join(f"{n}:{pw}\n" for n, pw in passwords.items())
    acl = make_acl(game, processes, names, world)
    for n, server, hosts in [(n, False, ()) for n in idents] + [(r.name, True, ("localhost", "127.0.0.1", *r.hosts))
                                                                 for r in routers]:
        d = out / n
        d.mkdir(exist_ok=True)
        os.chmod(d, 0o700)
        cert, key = ca.issue(n, server=server, hosts=hosts)
        _write(d / "cert.pem", cert)
        _write(d / "key.pem", key, secret=True)
        _write(d / "ca.pem", ca_pem)
        _write(d / IDENTITY_FILE, f"""# Identity {n!r} of game {game!r} ({sc.name}), made {made} by deploy.credentials.
# Keep this folder private: the password and key.pem prove this identity to the game's routers.
name = {_toml_str(n)}
game = {_toml_str(game)}
user = {_toml_str(n)}          # zenoh username (transport/auth/usrpwd); the router's ACL subject
password = {_toml_str(passwords[n])}
certificate = "cert.pem"      # mutual TLS on tls/ links; common name {n!r}
private_key = "key.pem"
ca = "ca.pem"                 # this set's CA: the only one these processes and routers trust
""", secret=True)
    for r in routers:
        d = out / r.name
        _write(d / USERS_FILE, users, secret=True)
        _write(d / ROUTER_FILE, router_config_text(r, game, passwords[r.name], acl, made), secret=True)
    del ca  # its private key is never written: this set cannot grow
    _write(out / "README.txt", "\n".join([
        f"Credentials of game {game!r} (scenario {sc.name}, {scenario_path}), made {made}; valid {days} days.",
        "",
        "One folder per identity: identity.toml (zenoh username + password), cert.pem / key.pem (TLS,",
        "common name = the identity), ca.pem (this set's CA; its private key was not kept). Router folders",
        f"also hold {ROUTER_FILE} (the router's zenoh config: authentication, mutual TLS, the ACL) and",
        f"{USERS_FILE} (every identity's password: the router checks sessions against it).",
        "",
        f"  python -m deploy.router -c {out / names[0] / ROUTER_FILE}",
        f"  python -m sim serve {scenario_path} --credentials {out}",
        f"  python -m agents.sensor --id {sc.sensors[0].id} --credentials {out}"
        + ("" if out.resolve() != default_dir(game).resolve() else "   (the default place: the flag may go)"),
        "",
        "Rights (the router's ACL denies everything else; nodes also drop a message whose source does not",
        "match its key):",
        "",
        *describe(game, processes, world),
        *(f"{n}  (router) carries the game's keys to and from other routers (mutual TLS, certificate {n!r})"
          for n in names),
        "",
    ]))
    _write(out / MANIFEST, json.dumps({"game": game, "scenario": sc.name, "made": made,
                                       "identities": idents + names, "routers": names}, indent=1))
    return CredentialSet(out, game, tuple(processes), tuple(names))


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m deploy.credentials", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", help="scenario TOML file (its sensors and UAVs get identities)")
    p.add_argument("--out", type=Path, help="folder to write (default: $XDG_CONFIG_HOME/mtt/<game>/, where "
                                            "processes look by default)")
    p.add_argument("--game", default=keys.DEFAULT_GAME, help="game name (default: %(default)s)")
    p.add_argument("--router", action="append", default=[], metavar="NAME[=HOST,...]",
                   help="a router of the game and the addresses other hosts reach it at (repeatable; "
                        "default: one router named 'router' on this host)")
    p.add_argument("--days", type=int, default=30, help="certificate validity in days (default: %(default)s)")
    p.add_argument("--world", choices=keys.WORLDS, default="sim",
                   help="the rights of a game with this world: external adds a detector-<i> identity per sensor "
                        "(docs/external-world.md; default: %(default)s)")
    cli.add_common_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    cli.setup_logging(args.verbose, args.quiet)
    try:
        keys.check_game(args.game)
    except keys.KeyExprError as exc:
        raise cli.UsageError(f"--game: {exc}", flag="--game", value=args.game) from None
    if args.days < 1:
        raise cli.UsageError(f"--days {args.days}: expected at least 1")
    routers = tuple(parse_router(r) for r in args.router) or (RouterSpec("router"),)
    out = args.out or default_dir(args.game)
    if out.exists() and not out.is_dir():
        raise CredentialsSetupError("--out", str(out), "exists and is not a folder")
    made = generate(args.scenario, out, args.game, routers, args.days, world=args.world)
    if not args.quiet:
        print(f"credentials: {len(made.processes)} processes and {len(made.routers)} router(s) of game "
              f"{args.game!r} in {out}/ (README.txt lists each identity's rights)")
        print(f"  router: python -m deploy.router -c {made.router_config()}", file=sys.stdout)
    return 0


def run() -> NoReturn:
    """Console script ``mtt-credentials``."""
    cli.run_main(main)


if __name__ == "__main__":
    run()
