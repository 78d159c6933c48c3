"""A live run a person can watch: Rerun's own web viewer served on loopback, and simulated time paced.

`WebViewer` starts the ``rerun`` executable shipped in rerun-sdk as ``rerun --serve-web --bind HOST
--web-viewer-port W --port G``: it serves the viewer's page on W and a gRPC proxy on G that keeps what the
run logs (up to its memory limit) for viewers that open late, as long as it lives.  The run streams to it
(``connect:rerun+http://HOST:G/proxy``); Rerun's Python ``serve_grpc`` / ``serve_web_viewer`` would listen
on every interface, the executable binds where it is told.  `Pacer` holds the loop to `speed` simulated
hours per wall second and says when the rows should go out, so that the viewer moves smoothly.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import quote

from viz.recording import LiveSink

from ..errors import UserError

__all__ = ["WebViewer", "Pacer", "LiveSession", "live_session", "viewer_sink", "is_loopback", "check_exposure",
           "DEFAULT_SPEED", "DEFAULT_LINGER"]

#: Simulated hours per wall second by default: a SISO cycle (116.5 h) in about two minutes.
DEFAULT_SPEED = 1.0
#: Seconds a live run keeps serving after its loop (Ctrl-C ends it sooner).
DEFAULT_LINGER = 600.0


def is_loopback(host: str) -> bool:
    """Whether `host` (a name or an address) is this machine's loopback interface only."""
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:  # another name: it may resolve to any interface
        return False


def parse_address(text: str, option: str, max_port: int) -> tuple[str, int]:
    """``HOST:PORT`` (``[IPv6]:PORT``; an empty host is 127.0.0.1) as the (address to bind, port); ``localhost``
    binds 127.0.0.1. A UserError naming `option` for anything else (two colons, a bare IPv6 address, a port outside
    1-`max_port`)."""
    import ipaddress

    form = (f"{option} {text!r}: expected HOST:PORT with a port in 1-{max_port} (an IPv6 address in brackets: "
            f"[::1]:PORT)")
    match = re.fullmatch(r"\[([0-9A-Fa-f:.]+)\]:(\d{1,5})|([^:\[\]]*):(\d{1,5})", text)
    if match is None:
        raise UserError(form)
    host, port = (match.group(1), match.group(2)) if match.group(1) is not None else (match.group(3), match.group(4))
    if not 1 <= int(port) <= max_port:
        raise UserError(form)
    host = "127.0.0.1" if host in ("", "localhost") else host
    try:
        ipaddress.ip_address(host)
    except ValueError:
        if not re.fullmatch(r"[A-Za-z0-9]([A-Za-z0-9.-]*[A-Za-z0-9])?", host):
            raise UserError(form) from None
    return host, int(port)


def check_exposure(option: str, host: str, public: bool) -> None:
    """Refuse a stream served on `host` other machines can reach unless `public` (then warn): it has no
    authentication."""
    if is_loopback(host):
        return
    if not public:
        raise UserError(f"{option}: {host} is reachable from other machines and the stream has no authentication; "
                        "serve on 127.0.0.1 (reach it through an SSH tunnel) or add --serve-public")
    print(f"warning: serving the run on {host} without authentication: anyone who can reach it can read the stream",
          file=sys.stderr)


class LiveSession:
    """``run --live`` / ``track --live``: the checked options, the web viewer while the command lives, the pace.

    Parameters
    ----------
    address : str
        ``HOST:PORT`` of the viewer's page (the gRPC proxy takes PORT + 1).
    speed : str
        Simulated hours per wall second, or ``"max"`` (unpaced).
    linger : float
        Seconds to keep serving after the loop.
    public : bool
        Allow an address other machines can reach (the stream has no authentication).
    sample_time : float
        The loop's step (h).

    Raises
    ------
    UserError
        A malformed address, a non-loopback one without `public`, a bad speed or linger.
    """

    def __init__(self, address: str, speed: str, linger: float, public: bool, sample_time: float):
        host, port = parse_address(address, "--live", 65534)  # the viewer takes PORT and PORT + 1
        check_exposure(f"--live {address!r}", host, public)
        self.pacer = None if speed == "max" else Pacer(_speed(speed), sample_time)
        if not (linger >= 0 and linger < float("inf")):
            raise UserError(f"--linger: expected seconds >= 0, got {linger:g}")
        self.linger_s = linger
        self.viewer = WebViewer(host, port)

    @property
    def sink(self) -> LiveSink:
        """The recorder's live sink."""
        return LiveSink("connect", url=self.viewer.stream_url)

    def __enter__(self) -> "LiveSession":
        self.viewer.__enter__()
        pace = "unpaced" if self.pacer is None else f"{self.pacer.speed:g} simulated h per s"
        print(f"live: open {self.viewer.page_url} ({pace}; the stream: {self.viewer.stream_url})", flush=True)
        return self

    def linger(self) -> bool:
        """Serve `linger` more seconds after the loop; False when Ctrl-C ended it."""
        if self.linger_s > 0:
            print(f"live: the run is over; serving it for {self.linger_s:g} s more (Ctrl-C to stop)", flush=True)
        return self.viewer.linger(self.linger_s)

    def exit_status(self, status: int, interrupted: bool) -> int:
        """The command's exit status after the loop: `status`, after the linger unless the loop was interrupted
        (130 when Ctrl-C ends the linger)."""
        return status if interrupted or self.linger() else 130

    def __exit__(self, *exc) -> None:
        self.viewer.close()


def live_session(address: str | None, speed: str | None, linger: float | None, public: bool, sample_time: float, *,
                 other_sinks: bool = False) -> LiveSession | None:
    """``--live``'s session (None without `address`), its options checked before any work.

    Raises
    ------
    UserError
        `speed` or `linger` without `address`, `address` with another live sink (`other_sinks`), or a
        bad option (see :class:`LiveSession`).
    """
    if address is None:
        if speed is not None or linger is not None:
            raise UserError("--speed and --linger pace and keep a --live run: add --live")
        return None
    if other_sinks:
        raise UserError("--live serves its own viewer: leave out --spawn, --connect and --serve")
    return LiveSession(address, speed or str(DEFAULT_SPEED), DEFAULT_LINGER if linger is None else linger, public,
                       sample_time)


def viewer_sink(*, spawn: bool = False, connect: str | None = None, serve: str | None = None,
                public: bool = False) -> LiveSink | None:
    """The live viewer sink of ``--spawn`` (only with a display), ``--connect URL`` or ``--serve HOST:PORT``.

    Raises
    ------
    UserError
        A malformed address, or one other machines can reach without `public`.
    """
    if spawn:
        if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            print("note: --spawn needs a display and none is available; the recording is saved only", file=sys.stderr)
            return None
        return LiveSink("spawn")
    if connect:
        if not re.fullmatch(r"rerun\+https?://[^/\s:]+:\d{1,5}(/proxy)?", connect):
            raise UserError(f"--connect {connect!r}: expected a viewer address such as rerun+http://127.0.0.1:9876/proxy")
        return LiveSink("connect", url=connect)
    if serve:
        host, port = parse_address(serve, "--serve", 65535)
        check_exposure(f"--serve {serve!r}", host, public)
        return LiveSink("serve", host=host, port=port)
    return None


#: The pace a run may be held to, simulated hours per wall second: slower than a thousandth (3.6 simulated s per
#: wall hour) the loop would seem stopped, faster than a million it is unpaced in all but name ('max').
SPEED_RANGE = (1e-3, 1e6)


def checked_speed(text: str, field: str, *, unpaced: bool = False) -> float:
    """`text` as a pace within :data:`SPEED_RANGE`; a UserError naming `field` and the range otherwise (and 'max',
    where `unpaced` is an option)."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    low, high = SPEED_RANGE
    if not low <= value <= high:
        raise UserError(f"{field} {text!r}: expected simulated hours per wall second in [{low:g}, {high:g}]"
                        + (" or 'max'" if unpaced else ""))
    return value


def _speed(text: str) -> float:
    return checked_speed(text, "--speed", unpaced=True)


@dataclass
class Pacer:
    """Simulated time at `speed` h per wall second over steps of `sample_time` h; rows out every `flush_s` s.

    :meth:`pause`, :meth:`resume` and :meth:`set_speed` may be called from another thread (the
    steering's): the loop, in :meth:`wait`, sees them within a twentieth of a second.
    """

    speed: float
    """Simulated hours per wall second (> 0)."""
    sample_time: float
    """The loop's step (h)."""
    flush_s: float = 0.25
    """Wall seconds between two sends of the rows to the viewer."""
    _start: float = field(default=0.0, repr=False)
    _flushed: float = field(default=0.0, repr=False)
    _done: int = field(default=0, repr=False)
    _paused_at: float | None = field(default=None, repr=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def start(self) -> None:
        with self._lock:
            self._start = self._flushed = time.monotonic()

    def wait(self, done: int) -> bool:
        """Sleep until `done` steps are due (and while paused); whether the rows should be sent now."""
        if not self._start:
            self.start()
        self._done = done
        while True:
            with self._lock:
                paused = self._paused_at is not None
                due = self._start + done * self.sample_time / self.speed
            delay = 0.05 if paused else due - time.monotonic()
            if delay <= 0:
                break
            time.sleep(min(delay, 0.05))
        now = time.monotonic()
        if now - self._flushed >= self.flush_s:
            self._flushed = now
            return True
        return False

    @property
    def paused(self) -> bool:
        """Whether the simulated time is held (:meth:`pause`)."""
        return self._paused_at is not None

    def pause(self) -> None:
        """Hold the simulated time from now (until :meth:`resume`)."""
        with self._lock:
            if self._paused_at is None:
                self._paused_at = time.monotonic()

    def resume(self) -> None:
        """Go on after :meth:`pause`, the time paused not counted."""
        with self._lock:
            if self._paused_at is not None:
                self._start += time.monotonic() - self._paused_at
                self._paused_at = None

    def set_speed(self, speed: float) -> None:
        """`speed` simulated hours per wall second from the step the loop is at."""
        with self._lock:
            now = self._paused_at if self._paused_at is not None else time.monotonic()
            if self._start:
                self._start = now - self._done * self.sample_time / speed
            self.speed = float(speed)

    def elapsed(self) -> float:
        """Wall seconds since the first step."""
        return time.monotonic() - self._start if self._start else 0.0


class WebViewer:
    """Rerun's web viewer and its gRPC proxy as a child process on `host` (see the module docstring).

    Parameters
    ----------
    host : str
        Address to bind (loopback unless the caller allowed more).
    web_port : int
        The page's port; the gRPC proxy takes ``web_port + 1``.
    """

    def __init__(self, host: str, web_port: int):
        self.host, self.web_port, self.grpc_port = host, web_port, web_port + 1
        self.process: subprocess.Popen | None = None

    @property
    def stream_url(self) -> str:
        """Where the run streams (and where a client such as ``rerun URL --save`` reads it)."""
        return f"rerun+http://{self._host()}:{self.grpc_port}/proxy"

    @property
    def page_url(self) -> str:
        """The page a person opens."""
        return f"http://{self._host()}:{self.web_port}/?url={quote(self.stream_url, safe='')}"

    def _host(self) -> str:
        return f"[{self.host}]" if ":" in self.host else self.host

    def __enter__(self) -> "WebViewer":
        for port in (self.web_port, self.grpc_port):
            if not _free(self.host, port):
                raise UserError(f"--live {self.host}:{self.web_port}: port {port} is in use (the viewer takes "
                                f"{self.web_port} and {self.grpc_port}); give another, e.g. --live {self.host}:"
                                f"{self.web_port + 10}")
        rerun = Path(sys.executable).with_name("rerun")
        self.process = subprocess.Popen([str(rerun), "--serve-web", "--bind", self.host, "--web-viewer-port",
                                         str(self.web_port), "--port", str(self.grpc_port)],
                                        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        deadline = time.monotonic() + 30.0
        while _free(self.host, self.grpc_port) or _free(self.host, self.web_port):
            if self.process.poll() is not None or time.monotonic() > deadline:
                status = self.process.returncode
                self.close()
                raise UserError(f"--live: Rerun's web viewer did not start on {self.host}:{self.web_port} "
                                f"(exit status {status})")
            time.sleep(0.1)
        return self

    def linger(self, seconds: float) -> bool:
        """Keep serving for `seconds` (or until Ctrl-C: then False), so that a viewer that opens late gets it all."""
        try:
            deadline = time.monotonic() + seconds
            while time.monotonic() < deadline and self.process.poll() is None:
                time.sleep(0.2)
            return True
        except KeyboardInterrupt:
            return False

    def close(self) -> None:
        """Stop the viewer: its whole process group (the ``rerun`` script runs the viewer binary as a child)."""
        if self.process is None:
            return
        for signal_number in (signal.SIGTERM, signal.SIGKILL):
            try:
                os.killpg(self.process.pid, signal_number)
            except ProcessLookupError:
                break
            try:
                self.process.wait(timeout=10)
                break
            except subprocess.TimeoutExpired:
                continue
        self.process = None

    def __exit__(self, *exc) -> None:
        self.close()


def _free(host: str, port: int) -> bool:
    """Whether nothing listens on host:port."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as probe:
        probe.settimeout(0.5)
        return probe.connect_ex((host, port)) != 0
