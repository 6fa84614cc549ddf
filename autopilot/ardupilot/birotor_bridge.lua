-- birotor bridge: hands ArduPilot's motors to the birotor daemon (a companion computer) when it
-- claims them after a motor failure, under the same take-over contract as `birotor sitl
-- --autopilot` (src/flight/takeover.rs; README, "Beside an autopilot"):
--
--  1. Claim: COMMAND_LONG MAV_CMD_USER_1 (31010) from the companion (BRTR_SYSID/BRTR_COMPID),
--     param1 = 1, addressed to this vehicle. Answered with COMMAND_ACK: ACCEPTED, or DENIED when
--     disarmed or another companion holds the motors. param1 = 0 releases them.
--  2. Commands: while claimed, each HIL_ACTUATOR_CONTROLS from the claimant drives the motors
--     (controls[n] = omega_n / omega_max in [0, 1], PX4's convention, birotor motor n) through
--     SRV_Channels:set_output_pwm_chan_timeout for BRTR_CMD_MS (15 ms, 1.5 periods at 100 Hz, as
--     applets/motor_failure_test.lua does): a stale command hands the motors back to the mixer.
--  3. Lapse: no command for BRTR_CLAIM_MS (500 ms), a release or a disarm ends the claim, said
--     with gcs:send_text; the companion must claim again.
--
-- PWM from controls with ArduPilot's own output map: throttle x in [0, 1] with thrust
-- (1 - e)·x + e·x² (MOT_THST_EXPO = e), so omega/omega_max = sqrt((1 - e)·x + e·x²), and
-- pwm = MOT_PWM_MIN + x·(MOT_PWM_MAX - MOT_PWM_MIN): the vehicle file's [pwm] map must mirror
-- these three parameters.
--
-- Not flown on a real ArduPilot here: tested with luac -p and against a stand-in of the bindings
-- (tests/lua/). Install: README, "Beside an autopilot".

local PARAM_TABLE_KEY = 93 -- any table key not used by another script on the vehicle
local PARAM_PREFIX = "BRTR_"
local UPDATE_MS = 5 -- the loop's period: a command is applied within this of its arrival

local MAV_CMD_USER_1 = 31010
local MSG_COMMAND_LONG = 76
local MSG_COMMAND_ACK = 77
local MSG_HIL_ACTUATOR_CONTROLS = 93
local MAV_RESULT_ACCEPTED = 0
local MAV_RESULT_DENIED = 2
local MAV_MODE_FLAG_SAFETY_ARMED = 128
local MAV_SEVERITY_WARNING = 4
local MAV_SEVERITY_NOTICE = 5
local MOTORS = 4

assert(param:add_table(PARAM_TABLE_KEY, PARAM_PREFIX, 9), "birotor: could not add param table")

local function bind_add_param(name, idx, default_value)
  assert(param:add_param(PARAM_TABLE_KEY, idx, name, default_value),
         string.format("birotor: could not add param %s", name))
  local p = Parameter()
  assert(p:init(PARAM_PREFIX .. name), string.format("birotor: could not find %s", name))
  return p
end

--[[
  // @Param: BRTR_ENABLE
  // @DisplayName: birotor bridge enable
  // @Values: 0:Disabled,1:Enabled
--]]
local BRTR_ENABLE = bind_add_param("ENABLE", 1, 1)
--[[
  // @Param: BRTR_SYSID
  // @DisplayName: the birotor companion's MAVLink system id
--]]
local BRTR_SYSID = bind_add_param("SYSID", 2, 1)
--[[
  // @Param: BRTR_COMPID
  // @DisplayName: the birotor companion's MAVLink component id (191: onboard computer)
--]]
local BRTR_COMPID = bind_add_param("COMPID", 3, 191)
--[[
  // @Param: BRTR_CMD_MS
  // @DisplayName: how long one companion command drives the motors
  // @Units: ms
--]]
local BRTR_CMD_MS = bind_add_param("CMD_MS", 4, 15)
--[[
  // @Param: BRTR_CLAIM_MS
  // @DisplayName: no companion command for this long ends the claim
  // @Units: ms
--]]
local BRTR_CLAIM_MS = bind_add_param("CLAIM_MS", 5, 500)
--[[
  // @Param: BRTR_MOT1 .. BRTR_MOT4
  // @DisplayName: the ArduPilot motor number (SERVOn_FUNCTION 33..36 = motor 1..4) that drives
  // birotor's motor 1..4 (its numbering: README, "Frames and units")
--]]
local BRTR_MOT = {}
for n = 1, MOTORS do
  BRTR_MOT[n] = bind_add_param("MOT" .. n, 5 + n, n)
end

local function now_ms()
  return millis():toint()
end

-- The claim: the companion's (sysid, compid), the time of its last command, the channels.
local claim = nil
local channels = nil
local ignored = 0

local function say(severity, text)
  gcs:send_text(severity, "birotor: " .. text)
end

-- The output channel of each birotor motor, from the SERVOn_FUNCTION assignments.
local function find_channels()
  local out = {}
  for n = 1, MOTORS do
    local chan = SRV_Channels:find_channel(32 + BRTR_MOT[n]:get())
    if chan == nil then
      return nil
    end
    out[n] = chan
  end
  return out
end

-- omega/omega_max -> PWM through ArduPilot's thrust curve (the inverse of the vehicle file's map).
local function pwm_of(fraction)
  local pwm_min = param:get("MOT_PWM_MIN") or 1000
  local pwm_max = param:get("MOT_PWM_MAX") or 2000
  local e = param:get("MOT_THST_EXPO") or 0.65
  if fraction ~= fraction then
    fraction = 0 -- NaN
  end
  local s = math.max(0, math.min(1, fraction))
  local s2 = s * s
  local x
  if e < 1e-9 then
    x = s2
  else
    local b = 1 - e
    x = (-b + math.sqrt(b * b + 4 * e * s2)) / (2 * e)
  end
  x = math.max(0, math.min(1, x))
  return math.floor(pwm_min + x * (pwm_max - pwm_min) + 0.5)
end

-- The header of ArduPilot's mavlink_message_t, as receive_chan hands it over: sender and message
-- id, and the payload zero-padded to `want` bytes (MAVLink 2 truncates trailing zeros). The
-- structure has a 1-byte sysid (291 bytes with the default payload size) or, from MAVLink 2.1, a
-- 4-byte one (298): the payload starts at byte 13 or 16.
local function decode(msg, want)
  if #msg < 16 then
    return nil
  end
  local magic, len = string.unpack("<BB", msg, 3)
  if magic ~= 0xFD and magic ~= 0xFE then
    return nil
  end
  local sysid, compid, msgid, ofs
  if #msg >= 298 then
    sysid, compid, msgid = string.unpack("<I4BI3", msg, 8)
    ofs = 16
  else
    sysid, compid, msgid = string.unpack("<BBI3", msg, 8)
    ofs = 13
  end
  local payload = string.sub(msg, ofs, ofs + math.min(len, want) - 1)
  payload = payload .. string.rep("\0", want - #payload)
  return sysid, compid, msgid, payload
end

local function ack(chan, result, sysid, compid)
  local payload = string.pack("<HBBiBB", MAV_CMD_USER_1, result, 0, 0, sysid, compid)
  mavlink:send_chan(chan, MSG_COMMAND_ACK, payload)
end

local function release(why)
  claim = nil
  say(MAV_SEVERITY_WARNING, "motors released (" .. why .. ")")
end

local function is_companion(sysid, compid)
  return sysid == BRTR_SYSID:get() and compid == BRTR_COMPID:get()
end

local function on_command_long(chan, sysid, compid, payload)
  -- param1..7 (float), command (uint16), target system and component (uint8), confirmation.
  local param1 = string.unpack("<f", payload, 1)
  local command, target_system, target_component = string.unpack("<HBB", payload, 29)
  if command ~= MAV_CMD_USER_1 then
    return
  end
  local me = param:get("MAV_SYSID") or param:get("SYSID_THISMAV") or 1
  if (target_system ~= 0 and target_system ~= me) or (target_component > 1) then
    return
  end
  if not is_companion(sysid, compid) then
    ack(chan, MAV_RESULT_DENIED, sysid, compid)
    return
  end
  if param1 == 0 then
    if claim then
      release("by the companion")
    end
    ack(chan, MAV_RESULT_ACCEPTED, sysid, compid)
    return
  end
  if param1 ~= 1 then
    ack(chan, MAV_RESULT_DENIED, sysid, compid)
    return
  end
  if not arming:is_armed() then
    say(MAV_SEVERITY_WARNING, "claim refused: disarmed")
    ack(chan, MAV_RESULT_DENIED, sysid, compid)
    return
  end
  channels = channels or find_channels()
  if channels == nil then
    say(MAV_SEVERITY_WARNING, "claim refused: no motor channels")
    ack(chan, MAV_RESULT_DENIED, sysid, compid)
    return
  end
  if claim == nil then
    claim = { sysid = sysid, compid = compid, last_ms = now_ms() }
    say(MAV_SEVERITY_NOTICE, string.format("motors claimed by %d/%d", sysid, compid))
  end
  ack(chan, MAV_RESULT_ACCEPTED, sysid, compid)
end

local function on_actuators(sysid, compid, payload)
  if claim == nil or sysid ~= claim.sysid or compid ~= claim.compid then
    ignored = ignored + 1
    if ignored <= 3 or (ignored & (ignored - 1)) == 0 then
      say(MAV_SEVERITY_WARNING, string.format("%d commands ignored: no claim", ignored))
    end
    return
  end
  -- time_usec, flags (uint64), controls[16] (float), mode (uint8).
  local mode = string.unpack("<B", payload, 81)
  local armed = (mode & MAV_MODE_FLAG_SAFETY_ARMED) ~= 0
  local timeout = BRTR_CMD_MS:get()
  for n = 1, MOTORS do
    local c = string.unpack("<f", payload, 17 + 4 * (n - 1))
    if not armed then
      c = 0
    end
    SRV_Channels:set_output_pwm_chan_timeout(channels[n], pwm_of(c), timeout)
  end
  claim.last_ms = now_ms()
end

local function update()
  if BRTR_ENABLE:get() == 0 then
    claim = nil
    return
  end
  for _ = 1, 8 do
    local msg, chan = mavlink:receive_chan()
    if msg == nil then
      break
    end
    local sysid, compid, msgid, payload = decode(msg, 81)
    if msgid == MSG_COMMAND_LONG then
      on_command_long(chan, sysid, compid, payload)
    elseif msgid == MSG_HIL_ACTUATOR_CONTROLS then
      on_actuators(sysid, compid, payload)
    end
  end
  if claim then
    if not arming:is_armed() then
      release("disarmed")
    elseif now_ms() - claim.last_ms >= BRTR_CLAIM_MS:get() then
      release("no command")
    end
  end
end

-- An error drops the claim (the overrides time out by themselves: the mixer flies) and the loop
-- starts again a second later, as the applets' protected wrappers do.
local function protected_wrapper()
  local ok, err = pcall(update)
  if not ok then
    claim = nil
    gcs:send_text(0, "birotor: internal error: " .. tostring(err))
    return protected_wrapper, 1000
  end
  return protected_wrapper, UPDATE_MS
end

mavlink:init(4, 10)
mavlink:register_rx_msgid(MSG_COMMAND_LONG)
mavlink:register_rx_msgid(MSG_HIL_ACTUATOR_CONTROLS)
-- The claim is the bridge's to answer, not the firmware's (which would say UNSUPPORTED, and the
-- companion would take that for a refusal).
if mavlink.block_command then
  mavlink:block_command(MAV_CMD_USER_1)
  say(MAV_SEVERITY_NOTICE, "bridge ready")
else
  say(MAV_SEVERITY_WARNING, "no block_command: firmware too old")
end

return protected_wrapper()
