"""``flsight certs``: the X.509 material of one deployment (a CA, one certificate per vehicle, one per
topside role).

The topside link is mutual TLS (``deploy/README.md``): the vehicle's router presents
``vehicle-<vehicle_id>.pem`` and accepts only clients whose certificate the deployment's CA signed;
the topside presents its role's certificate (``watcher.pem`` or ``operator.pem``) and accepts only a
router the same CA signed, that names the host it dialled. Access control
(:mod:`services.common.security`) then tells links apart by their certificate's common name: on the
vehicle, a watcher's from an operator's; on the topside, one vehicle's from another's.

Files written into the output folder (keys are PKCS#8 PEM, ECDSA P-256, mode 0600):

- ``ca.pem`` / ``ca-key.pem``: the deployment's certificate authority (keep the key offline once every
  certificate is issued: whoever holds it can mint any certificate of the deployment);
- ``vehicle-<vehicle_id>.pem`` / ``-key.pem``: server + client certificate of a vehicle's router (common
  name ``flsight-vehicle-<vehicle_id>``), with *that vehicle's own* host names and IP addresses as subject
  alternative names: no two vehicles' certificates share a name, so a router holding one vehicle's
  certificate cannot pass the name check at another vehicle's address;
- ``watcher.pem`` / ``operator.pem`` (and ``-key.pem``): client certificates of the two topside roles
  (common names :data:`WATCHER_COMMON_NAME`, :data:`OPERATOR_COMMON_NAME`); only the operator's machine
  gets ``operator-key.pem``, and the vehicle admits operator commands only over a link presenting it;
- ``users.txt``: the router's user/password dictionary (``user:password`` per line, zenoh's
  ``transport/auth/usrpwd/dictionary_file``), and ``<user>.password`` with each user's password alone,
  for a ``password_file`` setting. Users by default: ``vehicle`` (the vehicle's own services: once the
  router has a dictionary every session must log in), ``operator`` (may send operator commands),
  ``watcher`` (may only watch). Passwords are 32 random URL-safe characters. The router's dictionary
  holds them in clear: Zenoh's user/password check is a challenge-response keyed by the password itself
  (the router computes the HMAC of its nonce with the stored password), so a hash cannot stand in for it.
  What keeps a stolen ``users.txt`` from making anyone an operator is the operator's certificate: the
  vehicle admits commands only from ``operator`` over a link presenting ``operator.pem``, whose key never
  leaves the operator's machine.

X.509 is built with the ``cryptography`` package, never by hand.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import secrets
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from schemas.errors import FlsightError
from schemas.keys import check_id

from .security import OPERATOR_COMMON_NAME, VEHICLE_COMMON_NAME_PREFIX, WATCHER_COMMON_NAME

__all__ = [
    "CertsError",
    "CertPair",
    "CertificateInfo",
    "DeploymentCerts",
    "WATCHER_COMMON_NAME",
    "OPERATOR_COMMON_NAME",
    "ROLE_COMMON_NAMES",
    "DEFAULT_HOSTS",
    "DEFAULT_USERS",
    "vehicle_common_name",
    "hosts_by_vehicle",
    "parse_host_args",
    "create_ca",
    "issue_certificate",
    "create_deployment",
    "add_vehicle",
    "write_users",
    "describe_certificate",
]

# each topside role its own certificate: the vehicle's access control ties operator commands to the
# operator's (a watcher's machine holding the operator's password still cannot command)
ROLE_COMMON_NAMES: dict[str, str] = {"watcher": WATCHER_COMMON_NAME, "operator": OPERATOR_COMMON_NAME}
DEFAULT_HOSTS: tuple[str, ...] = ("localhost", "127.0.0.1")
DEFAULT_USERS: tuple[str, ...] = ("vehicle", "operator", "watcher")
_CA_DAYS = 3650
_LEAF_DAYS = 825


class CertsError(FlsightError):
    """Certificates cannot be created or read (file exists, CA missing, bad host name, bad id)."""


@dataclass(frozen=True)
class CertPair:
    """A PEM certificate and its PEM private key on disk, with the certificate's common name."""

    cert: Path
    key: Path
    common_name: str


@dataclass(frozen=True)
class CertificateInfo:
    """What a certificate says: subject and issuer common names, SANs, validity (UTC), usages."""

    common_name: str
    issuer_common_name: str
    dns_names: tuple[str, ...]
    ip_addresses: tuple[str, ...]
    not_before: dt.datetime
    not_after: dt.datetime
    is_ca: bool
    server_auth: bool
    client_auth: bool


@dataclass(frozen=True)
class DeploymentCerts:
    """Everything :func:`create_deployment` wrote: the CA, each vehicle's pair, each topside role's pair
    (``roles["watcher"]``, ``roles["operator"]``), the router's user dictionary and each user's password
    file."""

    out: Path
    ca: CertPair
    vehicles: dict[str, CertPair]
    roles: dict[str, CertPair]
    users_file: Path
    password_files: dict[str, Path] = field(default_factory=dict)


def vehicle_common_name(vehicle_id: str) -> str:
    """Common name of a vehicle router's certificate: ``flsight-vehicle-<vehicle_id>``."""
    try:
        check_id(vehicle_id)
    except ValueError as exc:
        raise CertsError(str(exc)) from None
    if vehicle_id == "*":
        raise CertsError("vehicle_id '*' matches every vehicle; a certificate names one")
    return f"{VEHICLE_COMMON_NAME_PREFIX}{vehicle_id}"


def _now() -> dt.datetime:
    return dt.datetime.now(dt.timezone.utc)


def _write_private(path: Path, data: bytes, force: bool) -> None:
    """Write a secret with mode 0600 from the start (never world-readable, even briefly)."""
    if path.exists() and not force:
        raise CertsError(f"{path} exists; pass force=True (--force) to overwrite it")
    if path.exists():
        path.unlink()
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _write_public(path: Path, data: bytes, force: bool) -> None:
    if path.exists() and not force:
        raise CertsError(f"{path} exists; pass force=True (--force) to overwrite it")
    path.write_bytes(data)


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )


def _san(hosts: Iterable[str]) -> list[x509.GeneralName]:
    names: list[x509.GeneralName] = []
    for h in hosts:
        h = h.strip()
        if not h:
            raise CertsError("empty host name in the certificate's subject alternative names")
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            if any(c.isspace() or c in "/:@" for c in h):
                raise CertsError(f"host {h!r} is neither an IP address nor a DNS name") from None
            names.append(x509.DNSName(h))
    return names


def _host_key(h: str) -> str:
    """A host as a certificate name matches it: IP addresses canonical, DNS names case-insensitive."""
    h = h.strip()
    try:
        return str(ipaddress.ip_address(h))
    except ValueError:
        return h.lower().rstrip(".")


def hosts_by_vehicle(
    vehicle_ids: Sequence[str], hosts: Sequence[str] | Mapping[str, Sequence[str]] | None
) -> dict[str, tuple[str, ...]]:
    """Each vehicle's own host names. ``hosts`` is a mapping ``vehicle_id -> hosts`` (every vehicle named,
    no host in two vehicles' lists), or, for a deployment of one vehicle, a plain list (``None``:
    :data:`DEFAULT_HOSTS`). A plain list for several vehicles is refused: it would give every vehicle's
    certificate every vehicle's names, and a router holding one of them would pass for any other."""
    if not isinstance(hosts, Mapping):
        if len(vehicle_ids) > 1:
            raise CertsError(
                f"{len(vehicle_ids)} vehicles need each its own host names, not one list for all (a "
                "certificate naming every vehicle's host lets that vehicle pass for any other): give "
                "hosts={'<vehicle_id>': [...]} (flsight certs: --host <vehicle_id>=<host>)"
            )
        hosts = {v: tuple(DEFAULT_HOSTS if hosts is None else hosts) for v in vehicle_ids}
    unknown = sorted(set(hosts) - set(vehicle_ids))
    if unknown:
        raise CertsError(f"hosts given for {unknown}, which are not among the vehicles {list(vehicle_ids)}")
    out: dict[str, tuple[str, ...]] = {}
    owner: dict[str, str] = {}
    for v in vehicle_ids:
        own = tuple(hosts.get(v, ()))
        if not own:
            raise CertsError(f"vehicle {v!r} has no host name (flsight certs: --host {v}=<host>)")
        for h in own:
            k = _host_key(h)
            if owner.get(k, v) != v:
                raise CertsError(
                    f"host {h!r} is given to both {owner[k]!r} and {v!r}: each vehicle's certificate "
                    "names only its own hosts"
                )
            owner[k] = v
        out[v] = own
    return out


def parse_host_args(vehicle_ids: Sequence[str], args: Sequence[str] | None) -> dict[str, tuple[str, ...]]:
    """``flsight certs --host`` values: ``<vehicle_id>=<host>`` gives one vehicle a name; a bare
    ``<host>`` is allowed only with a single vehicle. No ``--host`` at all: one vehicle gets
    :data:`DEFAULT_HOSTS`, a fleet is refused (see :func:`hosts_by_vehicle`)."""
    if not args:
        return hosts_by_vehicle(vehicle_ids, None)
    plain = [a for a in args if "=" not in a]
    if plain and len(vehicle_ids) > 1:
        raise CertsError(
            f"--host {plain[0]} names no vehicle: with several vehicles write --host <vehicle_id>={plain[0]}"
        )
    per: dict[str, list[str]] = {}
    for a in args:
        vid, sep, host = a.partition("=")
        if not sep:
            vid, host = vehicle_ids[0], a
        if not host:
            raise CertsError(f"--host {a!r}: empty host name")
        per.setdefault(vid, []).append(host)
    return hosts_by_vehicle(vehicle_ids, per)


def _existing_vehicle_names(out: Path, except_stem: str) -> dict[str, str]:
    """Host names already in the vehicle certificates in ``out`` (host -> file), but ``except_stem``."""
    names: dict[str, str] = {}
    for pem in sorted(out.glob("vehicle-*.pem")):
        if pem.name.endswith("-key.pem") or pem.stem == except_stem:
            continue
        info = describe_certificate(pem)
        for h in (*info.dns_names, *info.ip_addresses):
            names.setdefault(_host_key(h), pem.name)
    return names


def create_ca(
    out: str | Path, common_name: str = "flsight deployment CA", *, valid_days: int = _CA_DAYS, force=False
) -> CertPair:
    """Create a self-signed CA (``ca.pem``, ``ca-key.pem``) in ``out``; ``valid_days`` from now (UTC)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])
    now = _now()
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=valid_days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=True,
                crl_sign=True,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )  # fmt: skip
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    pair = CertPair(out / "ca.pem", out / "ca-key.pem", common_name)
    _write_private(pair.key, _key_pem(key), force)
    _write_public(pair.cert, cert.public_bytes(serialization.Encoding.PEM), force)
    return pair


def _load_ca(ca: CertPair) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    try:
        cert = x509.load_pem_x509_certificate(ca.cert.read_bytes())
        key = serialization.load_pem_private_key(ca.key.read_bytes(), password=None)
    except FileNotFoundError as exc:
        raise CertsError(f"CA file missing: {exc.filename}; create the deployment first") from None
    except ValueError as exc:
        raise CertsError(f"{ca.cert} / {ca.key}: not a PEM certificate and key: {exc}") from None
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise CertsError(f"{ca.key}: expected an EC private key, got {type(key).__name__}")
    return cert, key


def issue_certificate(
    ca: CertPair,
    out: str | Path,
    stem: str,
    common_name: str,
    hosts: Sequence[str] = (),
    *,
    server: bool,
    client: bool,
    valid_days: int = _LEAF_DAYS,
    force: bool = False,
) -> CertPair:
    """Issue a leaf certificate signed by ``ca``, written to ``out/<stem>.pem`` and ``out/<stem>-key.pem``.

    ``hosts`` (DNS names or IP addresses) become subject alternative names: a server certificate needs
    the names its clients dial (rustls checks them). ``server`` / ``client`` set the extended key usages
    serverAuth / clientAuth (a router that also dials other routers needs both).
    """
    if not (server or client):
        raise CertsError("a certificate must allow server or client authentication (or both)")
    if server and not hosts:
        raise CertsError(f"server certificate {common_name!r} needs at least one host name or IP address")
    ca_cert, ca_key = _load_ca(ca)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    key = ec.generate_private_key(ec.SECP256R1())
    now = _now()
    usages = ([ExtendedKeyUsageOID.SERVER_AUTH] if server else []) + (
        [ExtendedKeyUsageOID.CLIENT_AUTH] if client else []
    )
    builder = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)]))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(min(now + dt.timedelta(days=valid_days), ca_cert.not_valid_after_utc))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=False,
                crl_sign=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )  # fmt: skip
        .add_extension(x509.ExtendedKeyUsage(usages), critical=False)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False
        )
    )
    if hosts:
        builder = builder.add_extension(x509.SubjectAlternativeName(_san(hosts)), critical=False)
    cert = builder.sign(ca_key, hashes.SHA256())
    pair = CertPair(out / f"{stem}.pem", out / f"{stem}-key.pem", common_name)
    _write_private(pair.key, _key_pem(key), force)
    _write_public(pair.cert, cert.public_bytes(serialization.Encoding.PEM), force)
    return pair


def add_vehicle(
    out: str | Path,
    vehicle_id: str,
    hosts: Sequence[str] = DEFAULT_HOSTS,
    *,
    valid_days: int = _LEAF_DAYS,
    force: bool = False,
) -> CertPair:
    """Issue ``vehicle-<vehicle_id>.pem`` with the CA already in ``out`` (a new vehicle joins the fleet).

    Refuses a host name that another vehicle's certificate in ``out`` already names (each certificate
    names only its own vehicle's hosts)."""
    out = Path(out)
    ca = CertPair(out / "ca.pem", out / "ca-key.pem", "")
    vehicle_common_name(vehicle_id)  # a bad id fails before any file is read
    taken = _existing_vehicle_names(out, f"vehicle-{vehicle_id}")
    for h in hosts:
        if _host_key(h) in taken:
            raise CertsError(
                f"host {h!r} is already named by {taken[_host_key(h)]}: each vehicle's certificate names "
                f"only its own hosts; give {vehicle_id!r} its own (--host {vehicle_id}=<host>)"
            )
    return _issue_vehicle(ca, out, vehicle_id, hosts, valid_days, force)


def _issue_vehicle(
    ca: CertPair,
    out: Path,
    vehicle_id: str,
    hosts: Sequence[str],
    valid_days: int,
    force: bool,
) -> CertPair:
    return issue_certificate(
        ca, out, f"vehicle-{vehicle_id}", vehicle_common_name(vehicle_id), hosts,
        server=True, client=True, valid_days=valid_days, force=force,
    )  # fmt: skip


def write_users(
    out: str | Path, users: Sequence[str] = DEFAULT_USERS, *, force: bool = False
) -> tuple[Path, dict[str, Path]]:
    """Write the router's ``users.txt`` (``user:password`` lines) and one ``<user>.password`` per user,
    each 0600, with fresh random passwords. Returns the dictionary path and the password files."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if len(set(users)) != len(users) or not users:
        raise CertsError(f"users must be distinct and not empty, got {list(users)}")
    lines, files = [], {}
    for user in users:
        try:
            check_id(user, "user name")
        except ValueError as exc:
            raise CertsError(str(exc)) from None
        password = secrets.token_urlsafe(24)
        lines.append(f"{user}:{password}\n")
        files[user] = out / f"{user}.password"
        _write_private(files[user], password.encode() + b"\n", force)
    users_file = out / "users.txt"
    _write_private(users_file, "".join(lines).encode(), force)
    return users_file, files


def create_deployment(
    out: str | Path,
    vehicle_ids: Sequence[str] = ("auv1",),
    *,
    hosts: Sequence[str] | Mapping[str, Sequence[str]] | None = None,
    users: Sequence[str] = DEFAULT_USERS,
    valid_days: int = _LEAF_DAYS,
    force: bool = False,
) -> DeploymentCerts:
    """A new deployment in ``out``: CA, one certificate per vehicle (SANs: that vehicle's own ``hosts``,
    see :func:`hosts_by_vehicle`), one per topside role (:data:`ROLE_COMMON_NAMES`) and the user
    dictionary. Refuses to overwrite any existing file unless ``force``."""
    out = Path(out)
    if not vehicle_ids or len(set(vehicle_ids)) != len(vehicle_ids):
        raise CertsError(f"vehicle ids must be distinct and not empty, got {list(vehicle_ids)}")
    for vid in vehicle_ids:
        vehicle_common_name(vid)  # validates before anything is written
    own_hosts = hosts_by_vehicle(vehicle_ids, hosts)
    for names in own_hosts.values():
        _san(names)
    planned = [out / "ca.pem", out / "ca-key.pem", out / "users.txt"]
    planned += [out / f"{role}.pem" for role in ROLE_COMMON_NAMES]
    planned += [out / f"vehicle-{v}.pem" for v in vehicle_ids]
    existing = [str(p) for p in planned if p.exists()]
    if existing and not force:
        raise CertsError(f"{', '.join(existing)} exist(s); pass force=True (--force) to overwrite")
    ca = create_ca(out, force=force)
    # a new CA: certificates an earlier one signed in this folder are no neighbours to check against
    vehicles = {v: _issue_vehicle(ca, out, v, own_hosts[v], valid_days, force) for v in vehicle_ids}
    roles = {
        role: issue_certificate(
            ca, out, role, cn, (), server=False, client=True, valid_days=valid_days, force=force
        )
        for role, cn in ROLE_COMMON_NAMES.items()
    }
    users_file, password_files = write_users(out, users, force=force)
    return DeploymentCerts(out, ca, vehicles, roles, users_file, password_files)


def describe_certificate(path: str | Path) -> CertificateInfo:
    """Read a PEM certificate and say what it contains."""
    path = Path(path)
    try:
        cert = x509.load_pem_x509_certificate(path.read_bytes())
    except FileNotFoundError:
        raise CertsError(f"{path}: no such file") from None
    except ValueError as exc:
        raise CertsError(f"{path}: not a PEM certificate: {exc}") from None

    def cn(name: x509.Name) -> str:
        attrs = name.get_attributes_for_oid(NameOID.COMMON_NAME)
        return str(attrs[0].value) if attrs else ""

    dns: tuple[str, ...] = ()
    ips: tuple[str, ...] = ()
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        dns = tuple(san.get_values_for_type(x509.DNSName))
        ips = tuple(str(a) for a in san.get_values_for_type(x509.IPAddress))
    except x509.ExtensionNotFound:
        pass
    try:
        eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        server_auth = ExtendedKeyUsageOID.SERVER_AUTH in eku
        client_auth = ExtendedKeyUsageOID.CLIENT_AUTH in eku
    except x509.ExtensionNotFound:
        server_auth = client_auth = False
    try:
        is_ca = cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    except x509.ExtensionNotFound:
        is_ca = False
    return CertificateInfo(
        cn(cert.subject), cn(cert.issuer), dns, ips, cert.not_valid_before_utc, cert.not_valid_after_utc,
        is_ca, server_auth, client_auth,
    )  # fmt: skip
