#!/usr/bin/env python3
"""A small UDP proxy for the vehicle link: the SITL sends to --listen, the proxy forwards to the
daemon at --to from one socket of its own, and the daemon's answers go back to the SITL. Each
datagram is dropped independently with probability --drop in each direction (seeded), and
frames can be injected toward the daemon from the proxy's own address, which is the address the
daemon has locked to: that is how the tests play an unlucky or hostile vehicle link.

    python3 sitl/udp_proxy.py --listen 14541 --to 14540 --drop 0.5
    birotor sitl --link udpout:127.0.0.1:14541 ...
"""
import argparse
import random
import select
import socket
import struct
import threading
import time

ODOMETRY, HIL_ACTUATOR_CONTROLS = 331, 93


def frames(datagram):
    """(msgid, raw frame) of each MAVLink 2 frame in a datagram."""
    out, i = [], 0
    while i + 12 <= len(datagram) and datagram[i] == 0xFD:
        n = 10 + datagram[i + 1] + 2 + (13 if datagram[i + 2] & 1 else 0)
        out.append((int.from_bytes(datagram[i + 7:i + 10], "little"), datagram[i:i + n]))
        i += n
    return out


def time_usec(frame):
    """The first field of ODOMETRY and HIL_ACTUATOR_CONTROLS (MAVLink 2 trims trailing zeros)."""
    payload = frame[10:10 + frame[1]]
    return struct.unpack_from("<Q", payload.ljust(8, b"\0"))[0]


class Proxy:
    def __init__(self, to_port, listen_port=0, drop=0.0, seed=0, host="127.0.0.1",
                 drop_once=None):
        """`drop_once(msgid, frame)`: the first datagram holding a frame for which it is true
        is dropped, once (recorded in `dropped`). Every ODOMETRY and HIL_ACTUATOR_CONTROLS that
        arrives (dropped or not) is logged in `log` as (wall time, "state"/"command", msgid,
        time_usec, frame)."""
        self.to = (host, to_port)
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # faces the SITL
        self.front.bind((host, listen_port))
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # faces the daemon
        self.back.bind((host, 0))
        self.port = self.front.getsockname()[1]
        self.drop = drop
        self.rng = random.Random(seed)
        self.sitl = None
        self.counts = {"up": 0, "up_dropped": 0, "down": 0, "down_dropped": 0, "injected": 0}
        self.latest = {}  # MAVLink 2 message id -> the latest frame of that id seen going up
        self.drop_once = drop_once
        self.dropped = None  # (msgid, time_usec, wall time) of the datagram drop_once took
        self.log = []
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="udp-proxy", daemon=True)

    def start(self):
        self._thread.start()
        return self

    def set_drop(self, p):
        with self._lock:
            self.drop = p

    def inject(self, data):
        """Sends `data` to the daemon from the proxy's daemon-facing socket."""
        self.back.sendto(data, self.to)
        self.counts["injected"] += 1

    def _pass(self, data, direction):
        """Logs the frames of one datagram; False if drop_once takes it."""
        now, keep = time.monotonic(), True
        for msg_id, frame in frames(data):
            if direction == "state":
                self.latest[msg_id] = frame
            if msg_id in (ODOMETRY, HIL_ACTUATOR_CONTROLS):
                t = time_usec(frame)
                self.log.append((now, direction, msg_id, t, frame))
                if self.drop_once and self.dropped is None and self.drop_once(msg_id, frame):
                    self.dropped = (msg_id, t, now)
                    keep = False
        return keep

    def _lost(self):
        with self._lock:
            return self.drop > 0 and self.rng.random() < self.drop

    def _run(self):
        while not self._stop.is_set():
            ready, _, _ = select.select([self.front, self.back], [], [], 0.05)
            for s in ready:
                try:
                    data, addr = s.recvfrom(65536)
                except OSError:
                    continue
                if s is self.front:
                    self.sitl = addr
                    if not self._pass(data, "state"):
                        continue
                    if self._lost():
                        self.counts["up_dropped"] += 1
                    else:
                        self.counts["up"] += 1
                        self.back.sendto(data, self.to)
                elif self.sitl is not None:
                    if not self._pass(data, "command"):
                        continue
                    if self._lost():
                        self.counts["down_dropped"] += 1
                    else:
                        self.counts["down"] += 1
                        self.front.sendto(data, self.sitl)

    def close(self):
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2)
        self.front.close()
        self.back.close()


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--listen", type=int, required=True, help="port the SITL sends to")
    p.add_argument("--to", type=int, required=True, help="the daemon's vehicle port")
    p.add_argument("--drop", type=float, default=0.0, help="drop probability each way")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    proxy = Proxy(a.to, a.listen, a.drop, a.seed).start()
    try:
        while True:
            time.sleep(1)
            print(proxy.counts, flush=True)
    except KeyboardInterrupt:
        proxy.close()


if __name__ == "__main__":
    main()
