"""Fixtures for the end-to-end suite: the real `birotor sitl` and `birotor daemon` as
subprocesses, with the test as their ground station (a `birotor_mav.Gcs`)."""
import os
import pathlib
import signal
import socket
import subprocess
import sys

os.environ["MAVLINK20"] = "1"  # before pymavlink is imported
ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "sitl"))

import birotor_mav as bm  # noqa: E402
import pytest  # noqa: E402
from udp_proxy import Proxy  # noqa: E402

BIROTOR = ROOT / os.environ.get("BIROTOR_BIN", "target/release/birotor")  # relative: to ROOT
HOVER = "config/sitl-hover.toml"


def free_udp_port():
    """A UDP port that was free a moment ago (bound to port 0, then closed)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Program:
    """One `birotor` subprocess, its stdout and stderr going to a log file."""

    def __init__(self, name, args, log_path):
        self.name = name
        self.args = [str(BIROTOR), *map(str, args)]
        self.log_path = log_path
        self.log = open(log_path, "wb")
        self.proc = subprocess.Popen(self.args, cwd=ROOT, stdin=subprocess.DEVNULL,
                                     stdout=self.log, stderr=subprocess.STDOUT)

    def wait(self, timeout):
        return self.proc.wait(timeout=timeout)

    def stop(self, timeout=5.0):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()

    def output(self, limit=20000):
        text = pathlib.Path(self.log_path).read_text(errors="replace")
        if len(text) > limit:
            text = "[...]\n" + text[-limit:]
        state = "running" if self.proc.poll() is None else f"exit code {self.proc.returncode}"
        return f"$ {' '.join(self.args)}\n({state})\n{text}"


class Rig:
    """The ground station plus the daemon and the sitl wired to it on free loopback ports."""

    def __init__(self, tmp_path):
        self.tmp_path = tmp_path
        self.gcs = bm.Gcs("udpin:127.0.0.1:0")  # listening before the programs start
        self.gcs_port = self.gcs.port
        self.vehicle_port = free_udp_port()
        self.programs = {}
        self.proxy = None  # a Proxy on the vehicle link, between the sitl and the daemon

    def use_signing_key(self, key):
        """Writes `key` (32 bytes) to a key file for the programs' --signing-key, sets the
        ground station up to sign with it, and returns the file's path."""
        path = self.tmp_path / "signing.key"
        path.write_text(key.hex() + "\n")
        self.gcs.setup_signing(key)
        return path

    def _start(self, name, args):
        self.programs[name] = Program(name, args, self.tmp_path / f"{name}.log")
        return self.programs[name]

    def start_daemon(self, *args):
        return self._start("daemon", ["daemon", "--vehicle", f"udpin:127.0.0.1:{self.vehicle_port}",
                                      "--gcs", f"udpout:127.0.0.1:{self.gcs_port}", *args])

    def start_sitl(self, *args, name="sitl"):
        port = self.proxy.port if self.proxy else self.vehicle_port
        return self._start(name, ["sitl", "--link", f"udpout:127.0.0.1:{port}",
                                  "--gcs", f"udpout:127.0.0.1:{self.gcs_port}", *args])

    def start(self, sitl=(), daemon=(), proxy=None):
        """Starts the daemon, then the sitl; with `proxy` (a dict of Proxy arguments) the sitl
        talks to the daemon through a Proxy, `rig.proxy`."""
        self.start_daemon(*daemon)
        if proxy is not None:
            self.proxy = Proxy(self.vehicle_port, **proxy).start()
        self.start_sitl(*sitl)

    def close(self):
        for program in self.programs.values():
            program.stop()
        if self.proxy:
            self.proxy.close()
        self.gcs.close()


@pytest.fixture
def rig(request, tmp_path):
    if not BIROTOR.is_file():
        pytest.fail(f"{BIROTOR} is missing: build it first (cargo build --release)")
    rig = Rig(tmp_path)
    request.node.birotor_rig = rig
    try:
        yield rig
    finally:
        rig.close()


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item, call):
    """On failure, attach each program's output (and how it ended) to the test's report."""
    report = yield
    rig = getattr(item, "birotor_rig", None)
    if rig is not None and report.failed:
        for name, program in rig.programs.items():
            report.sections.append((f"birotor {name} output", program.output()))
    return report
