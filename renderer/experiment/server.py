"""Running an experiment: load the file, open the database, serve the app with uvicorn."""

from __future__ import annotations

import contextlib
import ipaddress
import re
import secrets
import socket
import sys
from collections.abc import Callable, Iterable
from pathlib import Path

from renderer.core.errors import RendererError, UsageError
from renderer.core.signals import StopRequests
from renderer.experiment.config import Experiment, load_experiment
from renderer.experiment.export import write_exports
from renderer.experiment.store import Store

# Seconds a stopping server waits for open requests (a clip being streamed) to finish.
GRACEFUL_SECONDS = 3


def default_db(experiment_path: str | Path) -> Path:
    """EXPERIMENT.sqlite beside the experiment file (experiment.sqlite inside a run-study
    folder given instead of a file): rerunning the same command resumes."""
    path = Path(experiment_path)
    return path / "experiment.sqlite" if path.is_dir() else path.with_suffix(".sqlite")


def _listen(host: str, port: int) -> socket.socket:
    try:
        address = ipaddress.ip_address(host)
    except ValueError:
        address = None
    family = socket.AF_INET6 if address is not None and address.version == 6 \
        else socket.AF_INET
    # proto=IPPROTO_TCP: asyncio sets TCP_NODELAY only on sockets that say they are TCP,
    # and without it every keep-alive response waits 40 ms for a delayed ACK (Nagle).
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        raise RendererError(f"cannot listen on {host}:{port} ({exc.strerror or exc})") \
            from None
    sock.listen(256)
    return sock


def _url(host: str, port: int) -> str:
    if host in ("0.0.0.0", "::"):
        host = socket.gethostname()   # a name other machines can use
    elif ":" in host:
        host = f"[{host}]"
    return f"http://{host}:{port}/"


def allowed_hosts(host: str, extra: Iterable[str] = ()) -> frozenset[str] | None:
    """The Host header names the server answers: this machine's loopback names, the
    address it listens on, and, listening on every interface, the machine's names and
    addresses; plus ``extra`` (e.g. a reverse proxy's public name). ``*`` in ``extra``:
    any (None)."""
    extra = [name.strip().lower() for name in extra if name.strip()]
    for name in extra:
        if not re.fullmatch(r"\*|[a-z0-9.:_-]+", name):
            raise UsageError(f"--allowed-hosts: {name!r} is not a host name or address")
    if "*" in extra:
        return None
    names = {"localhost", "127.0.0.1", "::1", host.lower().strip("[]"), *extra}
    if host in ("0.0.0.0", "::"):
        machine = {socket.gethostname(), socket.getfqdn()}
        names |= {n.lower() for n in machine}
        for name in machine:
            with contextlib.suppress(OSError):
                names |= {str(info[4][0]) for info in socket.getaddrinfo(name, None)}
        with contextlib.suppress(OSError):
            # The address of the interface with the default route: connecting a UDP
            # socket sends nothing, it only picks the route.
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
                probe.connect(("192.0.2.1", 9))
                names.add(probe.getsockname()[0])
    return frozenset(names)


def serve(experiment_path: str | Path, db: str | Path | None = None, *,
          host: str = "127.0.0.1", port: int = 8080, hosts: Iterable[str] = (),
          announce: Callable[[str], None] | None = None) -> None:
    """Serve the experiment until stopped: Ctrl-C, SIGTERM or SIGHUP end it cleanly
    (open requests get GRACEFUL_SECONDS) and then raise KeyboardInterrupt or Terminated.

    Prints the observers' URL and the admin URL (with a token made for this run) through
    ``announce`` (default: stdout), with the port actually bound (``port=0`` picks one).
    ``hosts``: Host header names allowed beside the default ones (``allowed_hosts``).
    The port is bound before the database is opened, so a port in use creates nothing.
    """
    if not 0 <= port <= 65535:
        raise UsageError(f"--port {port}: expected 0-65535")
    with StopRequests() as stops:
        # From here a termination signal is only recorded, and acted on at the checks
        # and by the server itself: never raised in the middle of the start-up.
        import uvicorn

        from renderer.experiment.app import create_app

        allowed = allowed_hosts(host, hosts)
        experiment = load_experiment(experiment_path)
        stops.check()
        sock = _listen(host, port)
        store = None
        try:
            store = Store(db or default_db(experiment_path), experiment)
            token = secrets.token_urlsafe(24)
            app = create_app(experiment, store, token, allowed)
            stops.check()
            bound = sock.getsockname()[1]
            say = announce or (lambda line: print(line, flush=True))
            for warning in experiment.warnings:
                print(f"run-experiment: warning: {warning}", file=sys.stderr)
            base = _url(host, bound)
            say(f"observers: {base}")
            say(f"admin: {base}admin?token={token}")
            say(f"database: {store.path.resolve()}")
            config = uvicorn.Config(app, log_level="warning", access_log=False,
                                    lifespan="off", server_header=False,
                                    timeout_graceful_shutdown=GRACEFUL_SECONDS)
            server = uvicorn.Server(config)

            def stop() -> None:
                server.should_exit = True

            stops.on_stop.append(stop)
            if stops.signum is not None:
                stop()
            server.run(sockets=[sock])
            stops.check()
        finally:
            with contextlib.suppress(OSError):
                sock.close()
            if store is not None:
                store.close()


def export(experiment_path: str | Path, db: str | Path | None, directory: str | Path
           ) -> list[Path]:
    """Write judgments.csv, rankings.csv and observers.csv of an existing database."""
    experiment: Experiment = load_experiment(experiment_path)
    store = Store(db or default_db(experiment_path), experiment, create=False)
    try:
        return write_exports(store, directory)
    finally:
        store.close()
