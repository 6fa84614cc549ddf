"""The ArduPilot bridge (autopilot/ardupilot/birotor_bridge.lua) run in an embedded Lua 5.3 (lupa;
ArduPilot's scripting is Lua 5.3) against a stand-in of the bindings it uses, as
libraries/AP_Scripting/docs/docs.lua documents them: param/Parameter, SRV_Channels (find_channel,
set_output_pwm_chan_timeout: an override lasting its timeout), arming, gcs:send_text, millis
(a uint32 userdata with :toint()), and mavlink (init, register_rx_msgid, block_command,
receive_chan handing over the C `mavlink_message_t` structure, send_chan). The scheduler calls
the function the script returns after the delay it returns.

Frames are the daemon's own (tests/fixtures/bridge/daemon_frames.hex, captured by the script
beside it from the real daemon in the monitor role) or pymavlink-encoded."""
import math
import os
import pathlib
import struct

os.environ.setdefault("MAVLINK20", "1")

import pytest  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

lupa = pytest.importorskip("lupa.lua53")

ROOT = pathlib.Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "autopilot" / "ardupilot" / "birotor_bridge.lua"
FRAMES = ROOT / "tests" / "fixtures" / "bridge" / "daemon_frames.hex"
CLAIM = 31010
PWM_MIN, PWM_MAX, EXPO = 1000, 2000, 0.65

STAND_IN = r"""
sim = { now = 0, armed = true, texts = {}, sent = {}, queue = {}, outputs = {}, calls = 0,
        registered = {}, blocked = {},
        params = { MOT_PWM_MIN = 1000, MOT_PWM_MAX = 2000, MOT_THST_EXPO = 0.65, SYSID_THISMAV = 1 },
        -- SERVOn_FUNCTION: motor 1..4 (functions 33..36) on outputs 0..3
        functions = { [33] = 0, [34] = 1, [35] = 2, [36] = 3 } }

local u32 = { __index = { toint = function(self) return self.v end } }
function millis() return setmetatable({ v = sim.now }, u32) end

param = {}
local tables = {}
function param:add_table(key, prefix, n) tables[key] = prefix; return true end
function param:add_param(key, idx, name, default)
  sim.params[tables[key] .. name] = default; return true
end
function param:get(name) return sim.params[name] end
function param:set(name, v) if sim.params[name] == nil then return false end sim.params[name] = v return true end
function Parameter()
  local p = {}
  function p:init(name) if sim.params[name] == nil then return false end self.name = name return true end
  function p:get() return sim.params[self.name] end
  return p
end

SRV_Channels = {}
function SRV_Channels:find_channel(func) return sim.functions[func] end
function SRV_Channels:set_output_pwm_chan_timeout(chan, pwm, timeout_ms)
  assert(math.type(chan) == "integer" and math.type(pwm) == "integer", "integers expected")
  sim.outputs[chan] = { pwm = pwm, ["until"] = sim.now + timeout_ms, timeout = timeout_ms }
  sim.calls = sim.calls + 1
end
-- What drives output `chan` now: the override while it lasts, else the mixer (nil).
function sim.override(chan)
  local o = sim.outputs[chan]
  if o and sim.now < o["until"] then return o.pwm end
  return nil
end

arming = {}
function arming:is_armed() return sim.armed end

gcs = {}
function gcs:send_text(severity, text)
  assert(#text <= 50, "STATUSTEXT holds 50 characters: " .. text)
  table.insert(sim.texts, text)
end

mavlink = {}
function mavlink:init(n, q) sim.init = { n, q } end
function mavlink:register_rx_msgid(id) sim.registered[id] = true; return true end
function mavlink:block_command(id) sim.blocked[id] = true; return true end
function mavlink:receive_chan()
  if #sim.queue == 0 then return nil end
  return table.remove(sim.queue, 1), 0, millis()
end
function mavlink:send_chan(chan, id, payload) table.insert(sim.sent, { chan, id, payload }); return true end
"""


def message_struct(frame, wide=False, filler=b"\0"):
    """A MAVLink 2 wire frame as ArduPilot's `mavlink_message_t` (what receive_chan returns):
    checksum, magic, len, flags, seq, sysid (1 byte, or 4 from MAVLink 2.1), compid, msgid,
    the payload buffer (padded with `filler` up to its 264 bytes), ck, signature (and, wide, the
    4-byte extended target)."""
    assert frame[0] == 0xFD
    n = frame[1]
    payload = frame[10:10 + n]
    ck = frame[10 + n:12 + n]
    sysid = struct.pack("<I", frame[5]) if wide else frame[5:6]
    head = ck + frame[0:5] + sysid + frame[6:10]
    body = payload + filler * (264 - n)
    out = head + body + ck + b"\0" * 13 + (b"\0" * 4 if wide else b"")
    assert len(out) == (298 if wide else 291)
    return out


def pwm_of(fraction):
    s2 = max(0.0, min(1.0, fraction)) ** 2
    b = 1 - EXPO
    x = (-b + math.sqrt(b * b + 4 * EXPO * s2)) / (2 * EXPO)
    return math.floor(PWM_MIN + max(0.0, min(1.0, x)) * (PWM_MAX - PWM_MIN) + 0.5)


class Bridge:
    """The script under the stand-in, stepped by its own scheduling."""

    def __init__(self, before=b""):
        # encoding=None: Lua strings are bytes both ways (frames are binary).
        self.lua = lupa.LuaRuntime(unpack_returned_tuples=True, encoding=None)
        self.lua.execute(STAND_IN.encode())
        self.lua.execute(before)
        self.sim = self.lua.globals().sim
        chunk = self.lua.eval(b"function(src) return assert(load(src, '=birotor_bridge.lua')) end")
        self.fn, self.delay = chunk(SCRIPT.read_bytes())()

    def run_ms(self, ms):
        """Runs the scheduler for `ms` of time."""
        end = self.sim.now + ms
        while self.sim.now + self.delay <= end:
            self.sim.now += self.delay
            self.fn, self.delay = self.fn()
        self.sim.now = end

    def queue(self, frame, **kw):
        q = self.sim.queue
        q[len(q) + 1] = message_struct(frame, **kw)

    def texts(self):
        return [t.decode() for t in self.sim.texts.values()]

    def sent(self):
        return [(s[1], s[2], bytes(s[3])) for s in self.sim.sent.values()]

    def acks(self):
        return [struct.unpack("<HBBiBB", p) for _, mid, p in self.sent() if mid == 77]

    def overrides(self):
        return [self.sim.override(c) for c in range(4)]


def daemon_frames():
    rows = [line.split() for line in FRAMES.read_text().splitlines() if line.strip()]
    return [(kind, bytes.fromhex(h)) for kind, h in rows]


def companion(sysid=1, compid=191):
    return mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)


def claim_frame(param1=1.0, sysid=1, compid=191, target=(1, 1)):
    mav = companion(sysid, compid)
    return bytes(mavlink.MAVLink_command_long_message(
        target[0], target[1], CLAIM, 0, param1, 0, 0, 0, 0, 0, 0).pack(mav))


def actuator_frame(controls, armed=True, sysid=1, compid=191):
    mav = companion(sysid, compid)
    c = list(controls) + [0.0] * (16 - len(controls))
    mode = mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
    return bytes(mavlink.MAVLink_hil_actuator_controls_message(0, c, mode, 0).pack(mav))


def controls_of(frame):
    m = mavlink.MAVLink(None).parse_char(frame)
    return list(m.controls[:4])


def test_the_script_loads_registers_its_messages_and_blocks_the_claim_command():
    b = Bridge()
    assert dict(b.sim.registered.items()) == {76: True, 93: True}
    assert dict(b.sim.blocked.items()) == {CLAIM: True}
    assert b.texts() == ["birotor: bridge ready"]
    assert b.delay == 5
    assert b.sim.params[b"BRTR_CMD_MS"] == 15 and b.sim.params[b"BRTR_CLAIM_MS"] == 500


def test_the_daemons_claim_is_acknowledged_and_its_commands_drive_the_motors_for_15_ms():
    b = Bridge()
    frames = daemon_frames()
    kinds = [k for k, _ in frames]
    # The daemon commands from the detection on and claims in the same step.
    assert kinds[:2] == ["HIL_ACTUATOR_CONTROLS", "COMMAND_LONG"], kinds[:3]
    b.queue(frames[0][1])
    b.run_ms(5)
    assert b.sim.calls == 0 and "birotor: 1 commands ignored: no claim" in b.texts()
    b.queue(frames[1][1])
    b.run_ms(5)
    assert b.acks() == [(CLAIM, 0, 0, 0, 1, 191)]
    assert "birotor: motors claimed by 1/191" in b.texts()
    for kind, frame in frames[2:]:
        assert kind == "HIL_ACTUATOR_CONTROLS"
        b.queue(frame)
        b.run_ms(5)  # applied within one loop period of its arrival
        want = [pwm_of(c) for c in controls_of(frame)]
        assert b.overrides() == want
        assert all(b.sim.outputs[c].timeout == 15 for c in range(4))
        b.run_ms(5)
    # Motor 2 failed: the daemon stops 4 and flies 1+3 (the captured flight), so the
    # outputs of motors 2 and 4 sit at MOT_PWM_MIN.
    last = b.overrides()
    assert last[1] == last[3] == PWM_MIN and last[0] > PWM_MIN and last[2] > PWM_MIN


def test_a_stale_daemon_hands_the_motors_back_to_the_mixer_then_the_claim_lapses():
    b = Bridge()
    b.queue(claim_frame())
    b.run_ms(5)
    b.queue(actuator_frame([0.6, 0.0, 0.6, 0.0]))
    b.run_ms(5)
    assert b.overrides() == [pwm_of(0.6), PWM_MIN, pwm_of(0.6), PWM_MIN]
    # Applied at t = 10 ms for 15 ms: still driving at 24 ms, the mixer's from 25 ms.
    b.run_ms(14)
    assert b.overrides()[0] == pwm_of(0.6)
    b.run_ms(1)
    assert b.overrides() == [None] * 4
    # No command for 500 ms from the last one (at 10 ms): released, said once.
    b.run_ms(480)
    assert not [t for t in b.texts() if "released" in t]
    b.run_ms(5)
    assert b.texts()[-1] == "birotor: motors released (no command)"
    calls = b.sim.calls
    b.queue(actuator_frame([0.6, 0.0, 0.6, 0.0]))
    b.run_ms(5)
    assert b.sim.calls == calls and b.overrides() == [None] * 4, "a lapsed claim drives nothing"
    # Claimed again, it drives again.
    b.queue(claim_frame())
    b.queue(actuator_frame([0.5, 0.5, 0.5, 0.5]))
    b.run_ms(5)
    assert b.overrides() == [pwm_of(0.5)] * 4


def test_claims_are_refused_disarmed_and_from_others_and_a_disarm_or_release_ends_one():
    b = Bridge()
    b.sim.armed = False
    b.queue(claim_frame())
    b.run_ms(5)
    assert b.acks()[-1][1] == mavlink.MAV_RESULT_DENIED
    assert "birotor: claim refused: disarmed" in b.texts()
    b.sim.armed = True
    b.queue(claim_frame(sysid=2))  # not BRTR_SYSID
    b.queue(claim_frame(compid=192))
    b.run_ms(5)
    assert [a[1] for a in b.acks()[-2:]] == [mavlink.MAV_RESULT_DENIED] * 2
    assert b.acks()[-1][4:] == (1, 192), "answered to the asker"
    b.queue(claim_frame(target=(2, 1)))  # another vehicle's: not answered
    b.run_ms(5)
    assert len(b.acks()) == 3
    b.queue(claim_frame())
    b.run_ms(5)
    assert b.acks()[-1][1] == mavlink.MAV_RESULT_ACCEPTED
    b.queue(actuator_frame([0.5] * 4, sysid=1, compid=192))  # not the claimant
    b.run_ms(5)
    assert b.overrides() == [None] * 4
    b.sim.armed = False
    b.run_ms(5)
    assert b.texts()[-1] == "birotor: motors released (disarmed)"
    b.sim.armed = True
    b.queue(claim_frame())
    b.queue(claim_frame(param1=0.0))
    b.run_ms(5)
    assert b.texts()[-1] == "birotor: motors released (by the companion)"
    assert [a[1] for a in b.acks()[-2:]] == [mavlink.MAV_RESULT_ACCEPTED] * 2


def test_bad_values_and_both_structure_layouts():
    b = Bridge()
    # MAVLink 2.1's wide structure, and the payload buffer's tail full of junk: the script reads
    # `len` bytes and pads the truncated frame with zeros itself.
    b.queue(claim_frame(), wide=True, filler=b"\xaa")
    b.run_ms(5)
    assert b.acks() == [(CLAIM, 0, 0, 0, 1, 191)]
    b.queue(actuator_frame([float("nan"), 1.7, -0.3, 1.0]), filler=b"\xaa")
    b.run_ms(5)
    assert b.overrides() == [PWM_MIN, PWM_MAX, PWM_MIN, PWM_MAX]
    # Not armed in the command: motors at MOT_PWM_MIN.
    b.queue(actuator_frame([0.7] * 4, armed=False), wide=True)
    b.run_ms(5)
    assert b.overrides() == [PWM_MIN] * 4
    # A garbage structure is dropped without an error.
    b.sim.queue[len(b.sim.queue) + 1] = b"\x00" * 10
    b.run_ms(5)
    assert not [t for t in b.texts() if "error" in t]


def test_the_pwm_map_is_the_vehicle_files():
    # pelican.toml [pwm]: 1000-2000 µs, expo 0.65 -- omega/omega_max = sqrt((1-e)x + e x^2).
    text = (ROOT / "config" / "pelican.toml").read_text()
    pwm = text[text.index("[pwm]"):]
    assert "min_us = 1000.0" in pwm and "max_us = 2000.0" in pwm and "thrust_expo = 0.65" in pwm
    for s in [0.0, 0.25, 0.5, 0.564, 1.0]:
        x = (pwm_of(s) - PWM_MIN) / (PWM_MAX - PWM_MIN)
        assert abs(math.sqrt((1 - EXPO) * x + EXPO * x * x) - s) < 1.2e-3  # 0.5 µs of rounding


def test_without_block_command_the_bridge_says_so():
    # Older firmware: ArduPilot would also answer the claim UNSUPPORTED; the bridge warns.
    b = Bridge(before=b"mavlink.block_command = nil")
    assert b.texts() == ["birotor: no block_command: firmware too old"]
