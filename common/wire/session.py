"""Zenoh session options shared by every PlanRL service, and the quality of service of each stream.

One machine, simplest: peers, the learner listening on 127.0.0.1 and the actors connecting to it. With
more parties (an evaluator, ``planrl results``) or several machines: a zenoh router in the middle and
every service a *client* of it. Peers do not relay for each other, and in zenoh 1.10 a router did not
forward between two peers that had no listen endpoint of their own (measured: 0 of 5 samples; clients
of the same router: 5 of 5), so services behind a router run in client mode. Multicast scouting is off everywhere: endpoints are explicit, so a run never joins a stranger's.
Measured choices (../shared/notes/zenoh_torch.md §1, §7):

- connect retry 250 ms doubling to 1000 ms: a service started before its peer links up within ~0.25 s
  of the peer appearing (zenoh's default backoff reaches 4 s, and short runs missed the link);
- experience (actor → learner) uses congestion control BLOCK: DROP lost 15-20 % of 600 KB messages to a
  slow subscriber, BLOCK lost none; the learner is the one consumer and must keep up anyway;
- weights and heartbeats (fan-out) use DROP: under BLOCK one frozen actor stalled the publisher 5 s;
- shared memory is off by default: it only helps on one host (3-5x for large messages) and needs a shared
  /dev/shm across containers.

TLS (``tls/`` endpoints plus certificate files) and user/password authentication are switched on by the
fields below; or ``zenoh_config_file`` supplies a complete zenoh JSON5 configuration instead.
"""

from __future__ import annotations

import dataclasses
import json
import socket
import time
from pathlib import Path
from typing import Any, Literal

import zenoh

from common.config import ConfigError
from common.wire.keys import check_name

Stream = Literal["experience", "weights", "announcement", "heartbeat"]


@dataclasses.dataclass(frozen=True)
class WireConfig:
    """How a service joins the zenoh network of one run (DESIGN.md §5)."""

    run: str = "default"
    """Run name: every key lives under planrl/<run>/."""
    mode: Literal["peer", "client", "router"] = "peer"
    """zenoh mode; peer everywhere by default (a peer whose endpoint is down keeps retrying in the
    background; a client fails at open() when no router answers)."""
    listen: tuple[str, ...] = ()
    """Endpoints to listen on, e.g. tcp/127.0.0.1:7447 or tcp/0.0.0.0:7447; empty: listen nowhere."""
    connect: tuple[str, ...] = ()
    """Endpoints to connect to (the learner's or the router's listen endpoint), e.g. tcp/learner:7447."""
    connect_retry_init_ms: int = 250
    """First wait before retrying a connect endpoint that is down [ms]."""
    connect_retry_max_ms: int = 1000
    """Longest wait between connect retries [ms]."""
    client_wait_s: float = 60.0
    """A client whose router is not up yet retries opening this long before giving up [s]."""
    shared_memory: bool = False
    """zenoh shared-memory transport between processes of one host."""
    tls_root_ca: str = ""
    """PEM file of the CA that signs the peers' certificates; needed with tls/ endpoints."""
    tls_certificate: str = ""
    """PEM certificate this service presents (listening side, and connecting side with mutual TLS)."""
    tls_private_key: str = ""
    """PEM private key of tls_certificate."""
    tls_mutual: bool = False
    """Require and present client certificates (mTLS)."""
    auth_user: str = ""
    """User name for zenoh's user/password authentication; empty: off."""
    auth_password: str = ""
    """Password of auth_user."""
    auth_dictionary_file: str = ""
    """File of user:password lines a listening service accepts."""
    zenoh_config_file: str = ""
    """A complete zenoh JSON5 configuration to use instead of the fields above (run still applies)."""

    def __post_init__(self) -> None:
        try:
            check_name("run name", self.run)
        except ValueError as error:
            raise ConfigError(f"wire.run: {error}") from None
        if self.mode not in ("peer", "client", "router"):
            raise ConfigError(f"wire.mode: {self.mode!r} is not one of peer, client, router")
        for field in ("listen", "connect"):
            for endpoint in getattr(self, field):
                if "/" not in endpoint:
                    raise ConfigError(f"wire.{field}: {endpoint!r} is not a zenoh endpoint like tcp/host:port")
        if self.mode == "client" and not self.connect:
            raise ConfigError("wire.connect: a client needs at least one endpoint to connect to")
        if not 0 < self.connect_retry_init_ms <= self.connect_retry_max_ms:
            raise ConfigError("wire.connect_retry_*: need 0 < connect_retry_init_ms <= connect_retry_max_ms")
        if self.client_wait_s < 0:
            raise ConfigError(f"wire.client_wait_s must not be negative, got {self.client_wait_s}")
        uses_tls = any(e.startswith("tls/") for e in (*self.listen, *self.connect))
        if uses_tls and not self.tls_root_ca and not self.zenoh_config_file:
            raise ConfigError("wire.tls_root_ca: tls/ endpoints need the CA certificate file")
        if any(e.startswith("tls/") for e in self.listen) and not (self.tls_certificate and self.tls_private_key):
            if not self.zenoh_config_file:
                raise ConfigError("wire.tls_certificate/tls_private_key: listening on tls/ needs both")
        if bool(self.auth_user) != bool(self.auth_password):
            raise ConfigError("wire.auth_user/auth_password: set both or neither")
        for field in ("tls_root_ca", "tls_certificate", "tls_private_key", "auth_dictionary_file", "zenoh_config_file"):
            path = getattr(self, field)
            if path and not Path(path).is_file():
                raise ConfigError(f"wire.{field}: file {path} does not exist")
        if self.zenoh_config_file:
            changed = [
                f.name
                for f in dataclasses.fields(self)
                if f.name not in ("run", "zenoh_config_file") and getattr(self, f.name) != f.default
            ]
            if changed:
                raise ConfigError(
                    f"wire.zenoh_config_file replaces the transport settings; remove {', '.join(changed)} "
                    "or put them in the file"
                )

    def with_endpoints(self, *, listen: tuple[str, ...] | None = None, connect: tuple[str, ...] | None = None) -> WireConfig:
        """A copy with other endpoints (what ``--listen``/``--connect`` flags do)."""
        return dataclasses.replace(
            self,
            listen=self.listen if listen is None else tuple(listen),
            connect=self.connect if connect is None else tuple(connect),
        )


def zenoh_settings(config: WireConfig) -> dict[str, Any]:
    """The zenoh configuration (JSON5 tree) the fields describe; used when no config file is given."""
    settings: dict[str, Any] = {
        "mode": config.mode,
        "listen": {"endpoints": list(config.listen)},
        "connect": {
            "endpoints": list(config.connect),
            "retry": {
                "period_init_ms": config.connect_retry_init_ms,
                "period_max_ms": config.connect_retry_max_ms,
                "period_increase_factor": 2,
            },
        },
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"shared_memory": {"enabled": config.shared_memory}},
    }
    link: dict[str, Any] = {}
    if config.tls_root_ca:
        link["root_ca_certificate"] = config.tls_root_ca
    if config.tls_certificate:
        link["listen_certificate"] = config.tls_certificate
        link["listen_private_key"] = config.tls_private_key
        if config.tls_mutual:
            link["connect_certificate"] = config.tls_certificate
            link["connect_private_key"] = config.tls_private_key
    if config.tls_mutual:
        link["enable_mtls"] = True
    if link:
        settings["transport"]["link"] = {"tls": link}
    usrpwd: dict[str, str] = {}
    if config.auth_user:
        usrpwd.update(user=config.auth_user, password=config.auth_password)
    if config.auth_dictionary_file:
        usrpwd["dictionary_file"] = config.auth_dictionary_file
    if usrpwd:
        settings["transport"]["auth"] = {"usrpwd": usrpwd}
    return settings


def zenoh_config(config: WireConfig) -> zenoh.Config:
    if config.zenoh_config_file:
        return zenoh.Config.from_file(config.zenoh_config_file)
    return zenoh.Config.from_json5(json.dumps(zenoh_settings(config)))


def open_session(config: WireConfig) -> zenoh.Session:
    """An open zenoh session; use it as ``with open_session(config) as session:``.

    A peer opens at once and links up in the background. A client fails to open while its router is
    down, so it is retried every connect_retry_max_ms for up to client_wait_s (services may start in any
    order). Never fork a process after this (a forked child's zenoh hangs): start workers with ``spawn``.
    """
    deadline = time.monotonic() + config.client_wait_s
    while True:
        try:
            return zenoh.open(zenoh_config(config))
        except zenoh.ZError as error:
            if config.mode != "client" or "Unable to connect" not in str(error) or time.monotonic() > deadline:
                raise
            time.sleep(config.connect_retry_max_ms / 1000)


_QOS: dict[str, dict[str, Any]] = {
    "experience": {"congestion_control": zenoh.CongestionControl.BLOCK, "priority": zenoh.Priority.DATA},
    "weights": {"congestion_control": zenoh.CongestionControl.DROP, "priority": zenoh.Priority.DATA_HIGH},
    # Rare and small, and a lost announcement means an unevaluated checkpoint: never dropped.
    "announcement": {"congestion_control": zenoh.CongestionControl.BLOCK, "priority": zenoh.Priority.DATA_HIGH},
    "heartbeat": {"congestion_control": zenoh.CongestionControl.DROP, "priority": zenoh.Priority.DATA_LOW},
}


def declare_publisher(session: zenoh.Session, key: str, stream: Stream) -> zenoh.Publisher:
    """A reliable publisher on ``key`` with the congestion control and priority of ``stream``."""
    if stream not in _QOS:
        raise ValueError(f"stream {stream!r}: one of {', '.join(_QOS)}")
    return session.declare_publisher(key, reliability=zenoh.Reliability.RELIABLE, **_QOS[stream])


def put(session: zenoh.Session, key: str, payload: bytes, stream: Stream) -> None:
    """One reliable sample on ``key`` with the QoS of ``stream`` (for keys that change, like checkpoint/<step>)."""
    if stream not in _QOS:
        raise ValueError(f"stream {stream!r}: one of {', '.join(_QOS)}")
    session.put(key, payload, **_QOS[stream])


def query(session: zenoh.Session, selector: str, timeout: float) -> tuple[list[bytes], list[str]]:
    """(payloads of the good replies, texts of the error replies) to ``selector``, every reply kept.

    zenoh consolidates replies on one key to the latest by default; a queryable answering several
    records on its own key (all results, all checkpoints) needs consolidation off.
    """
    payloads, errors = [], []
    for reply in session.get(selector, timeout=timeout, consolidation=zenoh.ConsolidationMode.NONE):
        if reply.ok:
            payloads.append(reply.ok.payload.to_bytes())
        else:
            errors.append(reply.err.payload.to_string())
    return payloads, errors


def free_tcp_endpoint(host: str = "127.0.0.1") -> str:
    """``tcp/<host>:<port>`` with a port the OS just reported free (for tests and one-machine runs)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind((host, 0))
        port = probe.getsockname()[1]
    return f"tcp/{host}:{port}"
