--[[
socpilot_battery.lua: an ArduPilot battery monitor fed by socpilot.

ArduPilot has no mainline battery backend that takes BATTERY_STATUS from
another MAVLink component. This script is one: it receives the
BATTERY_STATUS (message 147) that socpilot's battery component (180) sends,
decodes the payload itself, and hands it to a scripting battery monitor
(BATTn_MONITOR = 29) with battery:handle_scripting, so ArduPilot's own
battery failsafes, arming checks, logs and telemetry act on socpilot's
state of charge instead of a coulomb count that reads 100 % at boot.

Setup (see docs/ardupilot.md in socpilot for the whole list):
  SCR_ENABLE    = 1    scripting on (reboot), copy this file to APM/scripts/
  BATT_MONITOR  = 29   scripting backend for the instance named by SOCP_BATT
                       (reboot; then this script's SOCP_* parameters appear)
  BATT_CAPACITY = the pack's capacity in mAh, all parallel packs together
  BATT_LOW_MAH / BATT_CRT_MAH = remaining mAh for the low / critical
                       failsafe (with SOCP_MAH_SRC = 0 these follow SOC)

Parameters (table key 87, prefix SOCP_):
  SOCP_ENABLE   1      0 stops handing data over
  SOCP_BATT     1      ArduPilot battery instance: 1 = BATT_, 2 = BATT2_, ...
  SOCP_SYSID    0      socpilot's system id; 0 = this vehicle's own
                       (MAV_SYSID or SYSID_THISMAV)
  SOCP_COMPID   180    socpilot's battery component id
  SOCP_MAV_ID   0      BATTERY_STATUS.id to take (socpilot's
                       mavlink.battery_id); -1 takes any
  SOCP_TIMEOUT  5000   ms without a message before the battery is marked
                       unhealthy (socpilot sends at 2 Hz by default); until
                       then the last state is handed over again once a
                       second, so a socpilot restart (systemd's RestartSec
                       2 s, its start, one 2 Hz period) changes nothing
  SOCP_MAH_SRC  0      consumed mAh handed to ArduPilot: 0 = derived from
                       socpilot's SOC, BATTn_CAPACITY * (100 - SOC) / 100,
                       so ArduPilot's mAh failsafes act on SOC; 1 = socpilot's
                       counted mAh since it started
  SOCP_HOVER    1      1 applies socpilot's hover feed-forward (thrust.mode =
                       "feedforward"); 0 ignores it

Hover feed-forward: socpilot sends NAMED_VALUE_FLOAT "SOCP_HOVER" with the
MOT_THST_HOVER to fly with (0: give the vehicle its own back). The script
sets it with param:set, which changes the value in RAM and never saves it:
a PARAM_SET from socpilot would be saved to storage every time, thousands
of writes a day on flash or FRAM that wears. The value is bounded to 0.8 to
1.5 times the vehicle's own (and ArduPilot's 0.125 to 0.6875), applied only
while armed and MOT_HOVER_LEARN = 0 (the learner saves on disarm), and the
vehicle's own value is put back on every way out: socpilot's 0, SOCP_TIMEOUT
without a message (socpilot stopped or the link lost), a disarm, SOCP_HOVER
= 0, a script error; after a reboot the saved value is the vehicle's own,
as nothing else was saved. Someone else writing MOT_THST_HOVER meanwhile
(a ground station) makes that the vehicle's own. Once a second the script
reports the value flying as NAMED_VALUE_FLOAT "SOCP_HOVA": socpilot takes
it as the value to start from and as the sign that the script runs.

Field mapping (MAVLink unknown markers become "not provided"):
  voltages[]      pack voltage in voltages[0] (split over [0], [1] above
                  65.534 V), or one voltage per cell (cells 11-14 in
                  voltages_ext); an unreadable cell counts in the pack
                  voltage at the mean of the readable ones and is handed
                  over as 65535 mV
  current_battery cA -> current_amps (-1: NaN, unknown)
  battery_remaining % -> capacity_remaining_pct (-1: not provided)
  current_consumed / energy_consumed -> consumed_mah / consumed_wh
  temperature     cdegC -> temperature (INT16_MAX: NaN)
  healthy         true while messages arrive with a measured voltage and
                  charge_state is not FAILED; a FAILED message without a
                  voltage (socpilot's sampler is stale) keeps the last
                  voltage, unhealthy. One without a voltage that is not
                  FAILED (UNDEFINED: nothing measured since socpilot
                  started, as after a restart) is not handed over, so the
                  last state is held. Before the first voltage nothing is
                  handed over, so ArduPilot keeps the instance unhealthy
                  itself.

Silence: within SOCP_TIMEOUT the last state again once a second (ArduPilot
marks a scripting battery unhealthy 5 s after its last hand-over, and a
battery unhealthy for 5 s trips its "missing" failsafe); past it, the last
figures, unhealthy, current unknown (which turns ArduPilot's mAh failsafes
off), once a second: ArduPilot 4.6 and later then says "Battery N is
missing" after 5 s more, a failsafe without an action (docs/ardupilot.md).
]]

local MSG_BATTERY_STATUS = 147
local MSG_NAMED_VALUE_FLOAT = 251
local HOVER_NAME = "SOCP_HOVER"
local HOVER_REPORT = "SOCP_HOVA"
local HOVER_PARAM = "MOT_THST_HOVER"
local HOVER_RANGE = { 0.125, 0.6875 } -- ArduPilot's own for MOT_THST_HOVER
local HOVER_SCALE = { 0.8, 1.5 } -- of the vehicle's own value
local REPORT_MS = 1000
local PAYLOAD_LEN = 54 -- BATTERY_STATUS with its extensions
local UPDATE_MS = 100
local HOLD_MS = 1000 -- the last state again while socpilot is silent
local QUEUE_DEPTH = 5
local PARAM_TABLE_KEY = 87
local PARAM_PREFIX = "SOCP_"

-- MAVLink's "unknown" values for BATTERY_STATUS fields.
local NO_CELL_MV = 65535
local SPLIT_SLOT_MV = 65534
local UNKNOWN_TEMPERATURE = 32767
local CHARGE_STATE_FAILED = 5

local MAV_SEVERITY_WARNING = 4
local MAV_SEVERITY_INFO = 6

local NAN = 0 / 0

-- Parameters -----------------------------------------------------------

local PARAMS = {
  { "ENABLE", 1 },
  { "BATT", 1 },
  { "SYSID", 0 },
  { "COMPID", 180 },
  { "MAV_ID", 0 },
  { "TIMEOUT", 5000 },
  { "MAH_SRC", 0 },
  { "HOVER", 1 },
}

assert(param:add_table(PARAM_TABLE_KEY, PARAM_PREFIX, #PARAMS),
  "socpilot_battery: could not add parameter table")
for i, p in ipairs(PARAMS) do
  assert(param:add_param(PARAM_TABLE_KEY, i, p[1], p[2]),
    "socpilot_battery: could not add " .. PARAM_PREFIX .. p[1])
end

local function get(name)
  return param:get(PARAM_PREFIX .. name)
end

--- ArduPilot's parameter prefix of battery instance n (1-based):
--- BATT_, BATT2_ ... BATT9_, BATTA_ ... BATTG_.
local function batt_prefix(n)
  if n <= 1 then
    return "BATT_"
  elseif n <= 9 then
    return string.format("BATT%d_", n)
  end
  return string.format("BATT%s_", string.char(string.byte("A") + n - 10))
end

local function own_sysid()
  return param:get("MAV_SYSID") or param:get("SYSID_THISMAV") or 1
end

-- Decoding -------------------------------------------------------------

--- Header and payload of the mavlink_message_t that mavlink:receive_chan
--- returns. Two layouts exist (as in ArduPilot's modules/MAVLink/
--- mavlink_msgs.lua): 291 bytes with a one-byte sysid (payload at byte 13)
--- and, on firmware with MAVLink 2.1's 32-bit system ids, 298 bytes with a
--- four-byte sysid (payload at 16) and an extended target in the last four
--- bytes. The payload is cut to its length byte and zero-filled to the full
--- message: MAVLink 2 drops trailing zero bytes on the wire, and what lies
--- past the length in the structure is not this message's. Returns nil for
--- anything that is not a plausible message, or one with incompatibility
--- flags this script does not know.
local function split_message(msg)
  if type(msg) ~= "string" or #msg < 291 then
    return nil
  end
  local magic, len, incompat = string.byte(msg, 3, 5)
  if magic ~= 0xFD and magic ~= 0xFE then
    return nil
  end
  if magic == 0xFD and (incompat & 0xF8) ~= 0 then
    return nil
  end
  local h = { len = len }
  local ofs
  if #msg >= 298 then
    h.seq = string.byte(msg, 7)
    h.sysid = string.unpack("<I4", msg, 8)
    h.compid = string.byte(msg, 12)
    h.msgid = string.unpack("<I3", msg, 13)
    ofs = 16
  else
    h.seq, h.sysid, h.compid = string.byte(msg, 7, 9)
    h.msgid = string.unpack("<I3", msg, 10)
    ofs = 13
  end
  local n = math.min(len, PAYLOAD_LEN)
  local payload = string.sub(msg, ofs, ofs + n - 1)
  return h, payload .. string.rep("\0", PAYLOAD_LEN - #payload)
end

--- BATTERY_STATUS fields from a full-length payload (wire order: base
--- fields by size, then the extensions in declaration order).
local function decode(payload)
  local f = {}
  local pos
  f.current_consumed, f.energy_consumed, f.temperature, pos =
    string.unpack("<i4i4i2", payload)
  f.voltages = { string.unpack("<" .. string.rep("I2", 10), payload, pos) }
  pos = table.remove(f.voltages)
  f.current_battery, f.id, f.battery_function, f.type, f.battery_remaining,
    f.time_remaining, f.charge_state, pos =
    string.unpack("<i2BBBbi4B", payload, pos)
  f.voltages_ext = { string.unpack("<" .. string.rep("I2", 4), payload, pos) }
  pos = table.remove(f.voltages_ext)
  f.mode, f.fault_bitmask = string.unpack("<BI4", payload, pos)
  return f
end

--- Pack voltage (V, nil if unknown) and the cells (mV, NO_CELL_MV for an
--- unreadable one; empty when only the pack voltage is sent).
local function voltages_of(f)
  local v = f.voltages
  if v[1] == NO_CELL_MV then
    return nil, {}
  end
  if v[1] == SPLIT_SLOT_MV then
    -- A pack voltage above one slot: the slots add up.
    local mv = 0
    for i = 1, 10 do
      if v[i] == NO_CELL_MV then
        break
      end
      mv = mv + v[i]
    end
    return mv / 1000, {}
  end
  local cells = {}
  local last = 0
  for i = 1, 10 do
    cells[i] = v[i]
    if v[i] ~= NO_CELL_MV then
      last = i
    end
  end
  if last == 10 then
    -- Cells 11-14; 0 there means no cell (or an unreadable one before the
    -- last present).
    for i = 1, 4 do
      cells[10 + i] = f.voltages_ext[i] == 0 and NO_CELL_MV or f.voltages_ext[i]
      if f.voltages_ext[i] ~= 0 then
        last = 10 + i
      end
    end
  end
  if last == 1 then
    return v[1] / 1000, {} -- the pack voltage (a 1S pack reads the same)
  end
  local known, sum = 0, 0
  for i = last + 1, #cells do
    cells[i] = nil
  end
  for i = 1, last do
    if cells[i] ~= NO_CELL_MV then
      known = known + 1
      sum = sum + cells[i]
    end
  end
  return (sum + (last - known) * sum / known) / 1000, cells
end

--- The BattMonitorScript_State values for message `f`, as a plain table.
--- ctx: last_voltage (V or nil), capacity_mah, mah_from_soc. Returns nil
--- when no voltage has been known yet, and for a message that has none
--- and is not FAILED (nothing measured since socpilot started: no fault).
local function to_state(f, ctx)
  local volts, cells = voltages_of(f)
  if volts == nil and f.charge_state ~= CHARGE_STATE_FAILED then
    return nil
  end
  local s = {}
  s.healthy = volts ~= nil and f.charge_state ~= CHARGE_STATE_FAILED
  s.voltage = volts or ctx.last_voltage
  if s.voltage == nil then
    return nil
  end
  s.cell_voltages = cells
  s.cell_count = #cells
  s.current_amps = f.current_battery == -1 and NAN or f.current_battery / 100
  s.temperature = f.temperature == UNKNOWN_TEMPERATURE and NAN or f.temperature / 100
  local pct = f.battery_remaining
  if pct >= 0 and pct <= 100 then
    s.capacity_remaining_pct = pct
  end
  if ctx.mah_from_soc and s.capacity_remaining_pct and ctx.capacity_mah > 0 then
    s.consumed_mah = ctx.capacity_mah * (100 - pct) / 100
  elseif f.current_consumed >= 0 then
    s.consumed_mah = f.current_consumed
  else
    s.consumed_mah = NAN
  end
  s.consumed_wh = f.energy_consumed >= 0 and f.energy_consumed / 36 or NAN
  return s
end

--- The state after SOCP_TIMEOUT without a message: the last figures,
--- unhealthy, current unknown.
local function timed_out(last)
  local s = {}
  for k, v in pairs(last) do
    s[k] = v
  end
  s.healthy = false
  s.current_amps = NAN
  return s
end

-- ArduPilot side -------------------------------------------------------

--- Hands a state table to battery instance `n` (1-based).
local function hand_over(n, s)
  local st = BattMonitorScript_State()
  st:healthy(s.healthy)
  st:voltage(s.voltage)
  st:cell_count(s.cell_count)
  for i = 1, s.cell_count do
    st:cell_voltages(i - 1, s.cell_voltages[i])
  end
  if s.capacity_remaining_pct then
    st:capacity_remaining_pct(s.capacity_remaining_pct)
  end
  st:current_amps(s.current_amps)
  st:consumed_mah(s.consumed_mah)
  st:consumed_wh(s.consumed_wh)
  st:temperature(s.temperature)
  return battery:handle_scripting(n - 1, st)
end

mavlink:init(QUEUE_DEPTH, 2)
mavlink:register_rx_msgid(MSG_BATTERY_STATUS)
mavlink:register_rx_msgid(MSG_NAMED_VALUE_FLOAT)

-- Hover feed-forward ---------------------------------------------------

local hover = {
  own = nil, -- the vehicle's own MOT_THST_HOVER while socpilot's is applied
  applied = nil, -- what the script last set
  last_rx_ms = nil, -- when socpilot's last SOCP_HOVER arrived
  last_report_ms = nil,
  warned = {},
}

--- NAMED_VALUE_FLOAT fields: name (trailing NULs cut) and value.
local function decode_named_float(payload)
  local _, value, name = string.unpack("<I4fc10", payload)
  return (name:gsub("%z+$", "")), value
end

local function hover_warn(key, text)
  if not hover.warned[key] then
    gcs:send_text(MAV_SEVERITY_WARNING, "socpilot: " .. text)
    hover.warned[key] = true
  end
end

--- Puts the vehicle's own value back (in RAM: it was never saved).
local function hover_restore()
  if hover.own ~= nil then
    param:set(HOVER_PARAM, hover.own)
    hover.own, hover.applied = nil, nil
  end
end

--- Applies socpilot's value `v` (0 or less: restore), if allowed now.
local function hover_apply(v)
  if get("HOVER") == 0 then
    hover_restore()
    return
  end
  if v <= 0 or v ~= v then
    hover_restore()
    return
  end
  if (param:get("MOT_HOVER_LEARN") or 0) ~= 0 then
    hover_restore()
    hover_warn("learn", "hover feed-forward refused: set MOT_HOVER_LEARN 0")
    return
  end
  if not arming:is_armed() then
    hover_restore()
    return
  end
  local now_value = param:get(HOVER_PARAM)
  if now_value == nil then
    return
  end
  if hover.own == nil then
    hover.own = now_value
  elseif hover.applied ~= nil and math.abs(now_value - hover.applied) > 1e-6 then
    -- Written by someone else: that is the vehicle's own now.
    hover.own = now_value
    gcs:send_text(MAV_SEVERITY_INFO, string.format(
      "socpilot: %s changed to %.3f elsewhere", HOVER_PARAM, now_value))
  end
  local lo = math.max(HOVER_RANGE[1], hover.own * HOVER_SCALE[1])
  local hi = math.min(HOVER_RANGE[2], hover.own * HOVER_SCALE[2])
  local value = math.min(math.max(v, lo), hi)
  if param:set(HOVER_PARAM, value) then
    hover.applied = value
  end
end

--- The timeout, disarm and report side, every update.
local function hover_tick(now)
  if hover.own ~= nil then
    local silent = hover.last_rx_ms == nil or
      ((now - hover.last_rx_ms) & 0xFFFFFFFF) > get("TIMEOUT")
    if silent or not arming:is_armed() or get("HOVER") == 0 then
      hover_restore()
    end
  end
  if get("HOVER") ~= 0 and (hover.last_report_ms == nil or
      ((now - hover.last_report_ms) & 0xFFFFFFFF) >= REPORT_MS) then
    local v = param:get(HOVER_PARAM)
    if v ~= nil then
      gcs:send_named_float(HOVER_REPORT, v)
    end
    hover.last_report_ms = now
  end
end

local last_rx_ms = nil -- when the last accepted message arrived
local last_state = nil -- what was last handed over
local last_publish_ms = nil -- when it was
local last_timeout_ms = nil -- when the timed-out state was last handed over
local timed_out_reported = false
local backend_warned = false
local announced = false

--- socpilot's hover feed-forward in `msg`, if it is one: the value.
--- It comes from socpilot's onboard-computer component (191) or its
--- battery component (SOCP_COMPID).
local function accept_hover(h, payload)
  if h.msgid ~= MSG_NAMED_VALUE_FLOAT then
    return nil
  end
  if h.compid ~= 191 and h.compid ~= get("COMPID") then
    return nil
  end
  local name, value = decode_named_float(payload)
  if name ~= HOVER_NAME then
    return nil
  end
  return value
end

--- The fields of `msg` if it is socpilot's BATTERY_STATUS for us, or
--- (nil, nil, value) for its hover feed-forward.
local function accept(msg)
  local h, payload = split_message(msg)
  if not h then
    return nil
  end
  local sysid = get("SYSID")
  if sysid == nil or sysid <= 0 then
    sysid = own_sysid()
  end
  if h.sysid ~= sysid then
    return nil
  end
  if h.msgid ~= MSG_BATTERY_STATUS then
    return nil, nil, accept_hover(h, payload)
  end
  if h.compid ~= get("COMPID") then
    return nil
  end
  local f = decode(payload)
  local want_id = get("MAV_ID")
  if want_id >= 0 and f.id ~= want_id then
    return nil
  end
  return f, h
end

local function publish(n, s, now)
  last_publish_ms = now
  if not hand_over(n, s) and not backend_warned then
    gcs:send_text(MAV_SEVERITY_WARNING, string.format(
      "socpilot: %sMONITOR is not 29 (scripting)", batt_prefix(n)))
    backend_warned = true
  end
  last_state = s
end

local function update()
  local enabled = get("ENABLE") ~= 0
  local now = millis():toint()
  local n = math.floor(get("BATT"))
  local newest, header
  for _ = 1, QUEUE_DEPTH do
    local msg = mavlink:receive_chan()
    if msg == nil then
      break
    end
    local f, h, hover_value = accept(msg)
    if f then
      newest, header = f, h
    elseif hover_value ~= nil then
      hover.last_rx_ms = now
      hover_apply(hover_value)
    end
  end
  hover_tick(now)
  if not enabled then
    return -- drained, so re-enabling does not hand over old messages
  end

  if newest then
    last_rx_ms = now
    local s = to_state(newest, {
      last_voltage = last_state and last_state.voltage,
      capacity_mah = param:get(batt_prefix(n) .. "CAPACITY") or 0,
      mah_from_soc = get("MAH_SRC") == 0,
    })
    if s then
      if not announced then
        gcs:send_text(MAV_SEVERITY_INFO, string.format(
          "socpilot: battery %d from %d/%d", n, header.sysid, header.compid))
        announced = true
      end
      if timed_out_reported then
        gcs:send_text(MAV_SEVERITY_INFO, "socpilot: BATTERY_STATUS back")
        timed_out_reported = false
      end
      publish(n, s, now)
      return
    end
  end

  -- Nothing new: within the timeout, the last state again once a second
  -- (a socpilot restart stays healthy); past it, unhealthy, once a second,
  -- so the backend's own timeout never sees a gap.
  if not (last_rx_ms and last_state) then
    return
  end
  if ((now - last_rx_ms) & 0xFFFFFFFF) > get("TIMEOUT") then
    if not timed_out_reported then
      -- Within STATUSTEXT's 50 characters.
      gcs:send_text(MAV_SEVERITY_WARNING, string.format(
        "socpilot: battery %d unhealthy, silent %.1f s", n, get("TIMEOUT") / 1000))
      timed_out_reported = true
      last_timeout_ms = nil
    end
    if last_timeout_ms == nil or ((now - last_timeout_ms) & 0xFFFFFFFF) >= 1000 then
      publish(n, timed_out(last_state), now)
      last_timeout_ms = now
    end
  elseif last_publish_ms == nil or ((now - last_publish_ms) & 0xFFFFFFFF) >= HOLD_MS then
    publish(n, last_state, now)
  end
end

-- A decoding or binding error must not stop the script for the rest of
-- the flight: report it and carry on.
local function protected_update()
  local ok, err = pcall(update)
  if not ok then
    gcs:send_text(MAV_SEVERITY_WARNING, "socpilot: " .. tostring(err))
    pcall(hover_restore)
    return protected_update, 1000
  end
  return protected_update, UPDATE_MS
end

-- Test hook: tests/ardupilot/ sets this global to reach the pure parts.
-- ArduPilot never defines it.
if SOCPILOT_BATTERY_TEST then
  SOCPILOT_BATTERY_TEST.split_message = split_message
  SOCPILOT_BATTERY_TEST.decode = decode
  SOCPILOT_BATTERY_TEST.voltages_of = voltages_of
  SOCPILOT_BATTERY_TEST.to_state = to_state
  SOCPILOT_BATTERY_TEST.batt_prefix = batt_prefix
  SOCPILOT_BATTERY_TEST.decode_named_float = decode_named_float
end

gcs:send_text(MAV_SEVERITY_INFO, "socpilot_battery loaded")
return protected_update, UPDATE_MS
