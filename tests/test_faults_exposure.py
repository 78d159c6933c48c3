"""Exposure: the live stream has no authentication, so it is served on loopback only unless the user
says otherwise with --serve-public, and then with a printed warning."""

import subprocess
import sys

import pytest

from orchestrator.errors import UserError
from orchestrator.app.live import is_loopback, viewer_sink
from viz.recording import LiveSink

pytestmark = pytest.mark.hostile


@pytest.mark.parametrize("host, loopback", [
    ("127.0.0.1", True), ("127.8.9.1", True), ("::1", True), ("[::1]", True), ("localhost", True),
    ("0.0.0.0", False), ("::", False), ("192.168.1.20", False), ("plant-gateway.example", False), ("", False),
])
def test_only_loopback_addresses_count_as_loopback(host, loopback):
    assert is_loopback(host) is loopback


def test_serving_every_interface_is_refused_before_any_work():
    result = subprocess.run([sys.executable, "-m", "orchestrator", "run", "mimo_paper", "--serve", "0.0.0.0:9876"],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and "Traceback" not in result.stderr and not result.stdout
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "0.0.0.0 is reachable from other machines" in lines[0] and "--serve-public" in lines[0]


def test_serving_publicly_when_asked_warns(capsys):
    assert viewer_sink(serve="0.0.0.0:9876", public=True) == LiveSink("serve", host="0.0.0.0", port=9876)
    warning = capsys.readouterr().err.strip().splitlines()
    assert len(warning) == 1 and "without authentication" in warning[0]


def test_serving_on_loopback_needs_no_flag(capsys):
    assert viewer_sink(serve="127.0.0.1:9876") == LiveSink("serve", host="127.0.0.1", port=9876)
    assert viewer_sink(serve="[::1]:9000") == LiveSink("serve", host="::1", port=9000)
    assert capsys.readouterr().err == ""
    with pytest.raises(UserError, match="port in 1-65535"):
        viewer_sink(serve="127.0.0.1:99999")
