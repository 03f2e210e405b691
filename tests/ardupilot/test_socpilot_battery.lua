--[[
Tests of config/ardupilot/socpilot_battery.lua against the mock of the
ArduPilot scripting API (mock_ardupilot.lua), fed with real BATTERY_STATUS
payloads from socpilot (examples/battery_status_payloads.rs).

Usage: lua5.4 test_socpilot_battery.lua SCRIPT CASES
Prints PASS/FAIL per test and "N passed, M failed"; exits non-zero on any
failure.
]]

local SCRIPT, CASES = arg[1], arg[2]
assert(SCRIPT and CASES, "usage: test_socpilot_battery.lua SCRIPT CASES")
package.path = (arg[0]:match("^(.*)/") or ".") .. "/?.lua;" .. package.path
local mock = require("mock_ardupilot")
local all_cases = dofile(CASES)
local cases = {}
local cases_list = {} -- the BATTERY_STATUS ones
for _, c in ipairs(all_cases) do
  cases[c.name] = c
  if c.msgid == 147 then
    cases_list[#cases_list + 1] = c
  end
end

-- Harness ----------------------------------------------------------------

local passed, failed = 0, 0
local function test(name, fn)
  local ok, err = xpcall(fn, debug.traceback)
  if ok then
    passed = passed + 1
    print("PASS " .. name)
  else
    failed = failed + 1
    print("FAIL " .. name .. ": " .. tostring(err))
  end
end

local function fmt(x)
  if type(x) == "table" then
    local parts = {}
    for k, v in pairs(x) do
      parts[#parts + 1] = tostring(k) .. "=" .. fmt(v)
    end
    table.sort(parts)
    return "{" .. table.concat(parts, ", ") .. "}"
  end
  return tostring(x)
end

local function eq(got, want, what)
  if got ~= want then
    error(string.format("%s: got %s, want %s", what, fmt(got), fmt(want)), 2)
  end
end

local function near(got, want, tol, what)
  if type(got) ~= "number" or math.abs(got - want) > tol then
    error(string.format("%s: got %s, want %s +- %g", what, fmt(got), fmt(want), tol), 2)
  end
end

local function is_nan(x, what)
  if x == x then
    error(string.format("%s: got %s, want NaN", what, fmt(x)), 2)
  end
end

local function deep_eq(got, want, what)
  if type(want) == "table" then
    eq(type(got), "table", what)
    for k, v in pairs(want) do
      deep_eq(got[k], v, what .. "." .. tostring(k))
    end
    for k in pairs(got) do
      if want[k] == nil then
        error(string.format("%s: unexpected field %s", what, tostring(k)), 2)
      end
    end
  else
    eq(got, want, what)
  end
end

local function fromhex(h)
  return (h:gsub("..", function(b) return string.char(tonumber(b, 16)) end))
end

--- The mavlink_message_t that mavlink:receive_chan hands a script, for a
--- case. o: layout (291, or 298 with MAVLink 2.1's 32-bit sysid and
--- extended target), fill (byte past the payload), sysid, compid, msgid,
--- magic, incompat, len, payload (bytes).
local function struct(case, o)
  o = o or {}
  local payload = o.payload or fromhex(case.payload)
  local len = o.len or #payload
  local fill = string.char(o.fill or 0)
  local body = payload .. string.rep(fill, 264 - #payload) -- payload64[33]
  local sysid, compid = o.sysid or case.sysid, o.compid or case.compid
  local msgid, magic = o.msgid or case.msgid, o.magic or 0xFD
  local sig = string.pack("<I2", case.checksum) .. string.rep("\0", 13)
  local incompat = o.incompat or case.incompat or 0
  if (o.layout or 291) == 291 then
    return string.pack("<I2BBBBBBBI3", case.checksum, magic, len, incompat, 0, case.seq,
      sysid, compid, msgid) .. body .. sig
  end
  return string.pack("<I2BBBBBI4BI3", case.checksum, magic, len, incompat, 0, case.seq,
    sysid, compid, msgid) .. body .. sig .. string.pack("<I4", 0)
end

--- The script loaded in a fresh mock; returns the hook table, the mock
--- handle and a step(ms) that advances time and runs one update.
local function load(params)
  local env, ap = mock.new_env(params)
  env.SOCPILOT_BATTERY_TEST = {}
  local chunk = assert(loadfile(SCRIPT, "t", env))
  local fn, delay = chunk()
  eq(type(fn), "function", "script returns its update")
  eq(delay, 100, "update period")
  local function step(ms)
    ap.advance(ms or 100)
    local next_fn, next_delay = fn()
    eq(type(next_fn), "function", "update returns itself")
    eq(type(next_delay), "number", "update returns a delay")
    fn = next_fn
  end
  return env.SOCPILOT_BATTERY_TEST, ap, step
end

--- No text from the script's error handler (a binding rejected a value).
local function no_errors(ap)
  for _, t in ipairs(ap.texts) do
    if t.text:find("bad argument") or t.text:find("error") or t.text:find("%.lua:") then
      error("script error: " .. t.text, 2)
    end
  end
end

--- Feeds the named cases one per update; returns the handle_scripting
--- calls and the mock.
local function feed(names, params)
  local _, ap, step = load(params)
  for _, n in ipairs(names) do
    ap.push(struct(cases[n]))
    step()
  end
  no_errors(ap)
  return ap.calls, ap
end

local function texts_with(ap, pattern)
  local n = 0
  for _, t in ipairs(ap.texts) do
    if t.text:find(pattern) then
      n = n + 1
    end
  end
  return n
end

-- Decoding: every field as socpilot set it ------------------------------

test("every case was generated", function()
  for _, n in ipairs({ "flight", "cells", "cell_unreadable", "cells14", "split", "no_sample",
    "stale", "faults", "truncated_base", "estimator",
    "daemon_first", "daemon_soc", "daemon_load", "daemon_last" }) do
    assert(cases[n], "missing case " .. n)
    eq(cases[n].msgid, 147, n .. " msgid")
    eq(cases[n].compid, 180, n .. " compid")
  end
  -- Trailing zeros really were truncated on the wire.
  assert(cases.flight.len < 54, "flight payload truncated")
  assert(cases.truncated_base.len < 36, "truncated into the base fields")
end)

local T = load()
for _, c in ipairs(cases_list) do
  for _, layout in ipairs({ 291, 298 }) do
    for _, fill in ipairs({ 0x00, 0xAA }) do
      test(string.format("decode %s (%d-byte struct, fill 0x%02X)", c.name, layout, fill), function()
        local h, payload = T.split_message(struct(c, { layout = layout, fill = fill }))
        assert(h, "message accepted")
        eq(h.sysid, c.sysid, "sysid")
        eq(h.compid, c.compid, "compid")
        eq(h.msgid, 147, "msgid")
        eq(h.seq, c.seq, "seq")
        eq(h.len, c.len, "len")
        eq(#payload, 54, "payload zero-filled to full length")
        deep_eq(T.decode(payload), c.fields, c.name)
      end)
    end
  end
end

--- MAVLink's X.25 checksum over the wire header after STX, the payload and
--- the message's CRC_EXTRA (BATTERY_STATUS: 154, NAMED_VALUE_FLOAT: 170).
local CRC_EXTRA = { [147] = 154, [251] = 170 }
local function wire_crc(c)
  local bytes = string.pack("<BBBBBBI3", c.len, c.incompat, c.compat, c.seq, c.sysid,
    c.compid, c.msgid) .. fromhex(c.payload) .. string.char(CRC_EXTRA[c.msgid])
  local crc = 0xFFFF
  for i = 1, #bytes do
    local tmp = string.byte(bytes, i) ~ (crc & 0xFF)
    tmp = (tmp ~ (tmp << 4)) & 0xFF
    crc = ((crc >> 8) ~ (tmp << 8) ~ (tmp << 3) ~ (tmp >> 4)) & 0xFFFF
  end
  return crc
end

for _, c in ipairs(all_cases) do
  test("wire checksum of " .. c.name .. " (header and payload are what was sent)", function()
    eq(wire_crc(c), c.checksum, "X.25 + CRC_EXTRA")
  end)
end

test("unknown incompatibility flags: not decoded", function()
  eq(T.split_message(struct(cases.flight, { incompat = 0x08 })), nil, "flag 0x08")
  assert(T.split_message(struct(cases.flight, { incompat = 0x01 })), "signed (0x01) is fine")
end)

test("decode a MAVLink 1 frame (no extensions on the wire)", function()
  local full = fromhex(cases.flight.payload) .. string.rep("\0", 54)
  local h, payload = T.split_message(struct(cases.flight,
    { magic = 0xFE, payload = full:sub(1, 36), fill = 0x55 }))
  assert(h, "accepted")
  local f = T.decode(payload)
  eq(f.battery_remaining, 62, "base field")
  eq(f.time_remaining, 0, "extension absent")
  eq(f.charge_state, 0, "extension absent")
end)

test("reject what is not a message", function()
  eq(T.split_message(string.rep("\0", 100)), nil, "short string")
  eq(T.split_message(nil), nil, "nil")
  eq(T.split_message(struct(cases.flight, { magic = 0x00 })), nil, "bad magic")
end)

test("battery parameter prefixes", function()
  eq(T.batt_prefix(1), "BATT_", "1")
  eq(T.batt_prefix(2), "BATT2_", "2")
  eq(T.batt_prefix(9), "BATT9_", "9")
  eq(T.batt_prefix(10), "BATTA_", "10")
  eq(T.batt_prefix(16), "BATTG_", "16")
end)

-- What reaches battery:handle_scripting --------------------------------

test("flight: pack voltage, current, SOC and SOC-derived mAh", function()
  local calls = feed({ "flight" })
  eq(#calls, 1, "one hand-over")
  local s = calls[1]
  eq(s.idx, 0, "instance BATT_")
  eq(s.healthy, true, "healthy")
  near(s.voltage, 15.25, 1e-9, "voltage") -- Estimate volts 15.25
  eq(s.cell_count, 0, "no cells")
  near(s.current_amps, 12.00, 1e-9, "current") -- 12.345 A - 0.345 A bias
  eq(s.capacity_remaining_pct, 62, "SOC") -- 62.4 %
  near(s.consumed_mah, 1900, 1e-9, "5000 mAh x (100 - 62) %")
  near(s.consumed_wh, 18.5, 1e-9, "666 hJ")
  is_nan(s.temperature, "temperature unknown")
  eq(s.cycle_count, 65535, "cycle count not provided")
end)

test("SOCP_MAH_SRC = 1: socpilot's counted mAh", function()
  local calls = feed({ "flight" }, { SOCP_MAH_SRC = 1 })
  near(calls[1].consumed_mah, 1234, 1e-9, "counted mAh") -- 1234.4 mAh
end)

test("cells: one voltage per cell, pack voltage their sum", function()
  local s = feed({ "cells" })[1]
  eq(s.cell_count, 4, "cells")
  for i, mv in ipairs({ 4150, 4149, 4151, 3800 }) do
    eq(s.cell_voltages[i - 1], mv, "cell " .. i)
  end
  eq(s.cell_voltages[4], 0, "no fifth cell")
  near(s.voltage, 16.25, 1e-9, "sum of cells")
end)

test("an unreadable cell: 65535 mV, counted at the mean of the others", function()
  local s = feed({ "cell_unreadable" })[1]
  eq(s.cell_count, 4, "cells")
  eq(s.cell_voltages[1], 65535, "unreadable cell")
  near(s.voltage, (4000 + 4200 + 4100 + 4100) / 1000, 1e-9, "pack voltage")
  eq(s.healthy, true, "healthy")
end)

test("14S: cells 11-14 from voltages_ext", function()
  local s = feed({ "cells14" })[1]
  eq(s.cell_count, 14, "cells")
  eq(s.cell_voltages[10], 3800, "cell 11")
  eq(s.cell_voltages[12], 1, "cell 13 measured 0 V, sent as 1 mV")
  eq(s.cell_voltages[13], 3800, "cell 14")
  near(s.voltage, (13 * 3800 + 1) / 1000, 1e-9, "sum")
end)

test("above 65.534 V: the split pack voltage adds up", function()
  local s = feed({ "split" })[1]
  near(s.voltage, 70.0, 1e-9, "pack voltage")
  eq(s.cell_count, 0, "no cells")
end)

test("nothing measured yet: nothing handed over", function()
  local calls = feed({ "no_sample", "stale" })
  eq(#calls, 0, "no voltage ever known")
end)

test("nothing measured after a restart (UNDEFINED): not handed over, held", function()
  local _, ap, step = load()
  ap.push(struct(cases.flight))
  step()
  for _ = 1, 15 do
    ap.push(struct(cases.no_sample))
    step()
  end
  eq(#ap.calls, 2, "only the hold at 1 s")
  eq(ap.calls[2].healthy, true, "held healthy")
  near(ap.calls[2].voltage, 15.25, 1e-9, "the last voltage")
  eq(texts_with(ap, "unhealthy"), 0, "nothing said")
  no_errors(ap)
end)

test("stale after flight: last voltage, unhealthy, current unknown", function()
  local calls = feed({ "flight", "stale" })
  eq(#calls, 2, "two hand-overs")
  local s = calls[2]
  eq(s.healthy, false, "FAILED is unhealthy")
  near(s.voltage, 15.25, 1e-9, "last voltage kept, never 0 V")
  is_nan(s.current_amps, "current unknown")
  eq(s.capacity_remaining_pct, 62, "SOC kept")
  near(s.consumed_mah, 1900, 1e-9, "mAh kept")
end)

test("battery faults on fresh data: healthy monitor, critical SOC", function()
  local s = feed({ "faults" })[1]
  eq(s.healthy, true, "the monitor works; the battery is the problem")
  eq(s.capacity_remaining_pct, 15, "SOC") -- 14.6 %
  near(s.consumed_mah, 4250, 1e-9, "5000 x 85 %")
end)

test("truncated into the base fields: SOC 0 % is still 0 %", function()
  local s = feed({ "truncated_base" })[1]
  eq(s.capacity_remaining_pct, 0, "SOC")
  near(s.consumed_mah, 5000, 1e-9, "all used")
  eq(s.healthy, true, "healthy")
end)

test("the real estimator's message: 80 % less 60 s at 20 A", function()
  local s = feed({ "estimator" })[1]
  eq(s.healthy, true, "healthy")
  -- 20 A for 60 s out of 5 Ah is 6.7 %: 73 %.
  eq(s.capacity_remaining_pct, 73, "SOC")
  near(s.current_amps, 20.0, 0.5, "current")
  assert(s.voltage > 14.8 and s.voltage < 16.8, "4S voltage: " .. s.voltage)
  near(s.consumed_mah, 5000 * (100 - 73) / 100, 1e-9, "mAh")
  near(s.consumed_wh, cases.estimator.fields.energy_consumed / 36, 1e-9, "Wh")
end)

test("every hand-over passes the binding's argument checks", function()
  local names = {}
  for _, c in ipairs(cases_list) do
    names[#names + 1] = c.name
  end
  local calls = feed(names)
  assert(#calls >= #names - 1, "hand-overs: " .. #calls)
end)

-- The running daemon's own frames ------------------------------------------

--- What the script must hand over for a message with fields `f` (pack
--- voltage only, as the daemon sends), BATT_CAPACITY 5000, SOCP_MAH_SRC 0.
local function expect_from_fields(s, f, what)
  eq(s.healthy, f.charge_state ~= 5, what .. " healthy")
  near(s.voltage, f.voltages[1] / 1000, 1e-9, what .. " voltage = voltages[0]")
  eq(s.cell_count, 0, what .. " no cells")
  if f.current_battery == -1 then
    is_nan(s.current_amps, what .. " current unknown")
  else
    near(s.current_amps, f.current_battery / 100, 1e-9, what .. " current")
  end
  if f.battery_remaining >= 0 then
    eq(s.capacity_remaining_pct, f.battery_remaining, what .. " SOC")
    near(s.consumed_mah, 5000 * (100 - f.battery_remaining) / 100, 1e-9, what .. " mAh")
  else
    eq(s.capacity_remaining_pct, 255, what .. " SOC not provided")
  end
end

for _, n in ipairs({ "daemon_first", "daemon_soc", "daemon_load", "daemon_last" }) do
  test("the daemon's frame " .. n .. ": handed over as sent", function()
    local c = cases[n]
    local calls = feed({ n })
    if c.fields.voltages[1] == 65535 then
      eq(#calls, 0, "no voltage yet: nothing handed over")
      return
    end
    eq(#calls, 1, "one hand-over")
    expect_from_fields(calls[1], c.fields, n)
  end)
end

test("the daemon's frames in order: a full pack, then a hover load", function()
  local calls = feed({ "daemon_first", "daemon_soc", "daemon_load", "daemon_last" })
  local soc, load, last = calls[#calls - 2], calls[#calls - 1], calls[#calls]
  eq(soc.capacity_remaining_pct, cases.daemon_soc.fields.battery_remaining, "SOC")
  assert(soc.capacity_remaining_pct >= 95, "a full simulated pack: " .. soc.capacity_remaining_pct)
  assert(load.current_amps > 5, "hover current: " .. load.current_amps)
  assert(last.voltage < soc.voltage, "the voltage sags under load")
  assert(last.capacity_remaining_pct <= soc.capacity_remaining_pct, "SOC does not rise")
  for i, s in ipairs(calls) do
    eq(s.healthy, true, "healthy " .. i)
    assert(s.voltage > 4 * 3.3 and s.voltage < 4 * 4.25, "4S voltage: " .. s.voltage)
  end
end)

-- Which messages are taken ----------------------------------------------

test("registers BATTERY_STATUS", function()
  local _, ap = load()
  assert(ap.initialised, "mavlink:init called")
  assert(ap.rx_ids[147], "147 registered")
end)

test("ignores other components, systems, ids and messages", function()
  local _, ap, step = load()
  local c = cases.flight
  ap.push(struct(c, { compid = 1 })) -- the autopilot's own BATTERY_STATUS
  step()
  ap.push(struct(c, { sysid = 2 }))
  step()
  local other_id = fromhex(c.payload)
  other_id = other_id:sub(1, 32) .. "\1" .. other_id:sub(34) -- BATTERY_STATUS.id = 1
  ap.push(struct(c, { payload = other_id }))
  step()
  ap.rx_ids[0] = true -- another script receives HEARTBEATs through the shared queue
  ap.push(struct(c, { msgid = 0 }), 0)
  step()
  eq(#ap.calls, 0, "nothing taken")
  ap.push(struct(c))
  step()
  eq(#ap.calls, 1, "socpilot's message taken")
  no_errors(ap)
end)

test("SOCP_MAV_ID = -1 takes any battery id", function()
  local _, ap, step = load({ SOCP_MAV_ID = -1 })
  local p = fromhex(cases.flight.payload)
  ap.push(struct(cases.flight, { payload = p:sub(1, 32) .. "\3" .. p:sub(34) }))
  step()
  eq(#ap.calls, 1, "taken")
end)

test("SOCP_SYSID = 0 follows the vehicle's system id", function()
  local _, ap, step = load({ SYSID_THISMAV = 7 })
  ap.push(struct(cases.flight, { sysid = 1 }))
  step()
  eq(#ap.calls, 0, "system 1 is not this vehicle")
  ap.push(struct(cases.flight, { sysid = 7 }))
  step()
  eq(#ap.calls, 1, "system 7 is")
  -- MAV_SYSID (newer firmware) wins over SYSID_THISMAV.
  local _, ap2, step2 = load({ SYSID_THISMAV = 7, MAV_SYSID = 9 })
  ap2.push(struct(cases.flight, { sysid = 9, layout = 298 }))
  step2()
  eq(#ap2.calls, 1, "MAV_SYSID")
  -- An explicit SOCP_SYSID.
  local _, ap3, step3 = load({ SOCP_SYSID = 3 })
  ap3.push(struct(cases.flight, { sysid = 3 }))
  step3()
  eq(#ap3.calls, 1, "SOCP_SYSID")
end)

test("several queued messages: the newest is handed over", function()
  local _, ap, step = load()
  ap.push(struct(cases.flight))
  ap.push(struct(cases.faults))
  step()
  eq(#ap.calls, 1, "one hand-over")
  eq(ap.calls[1].capacity_remaining_pct, 15, "the later message")
end)

test("a lying length byte or garbage does not stop the script", function()
  local _, ap, step = load()
  ap.push(string.rep("x", 10))
  ap.push(struct(cases.flight, { len = 255, fill = 0xAA }))
  step()
  eq(#ap.calls, 1, "decoded the first 54 bytes")
  eq(ap.calls[1].capacity_remaining_pct, 62, "base fields")
  no_errors(ap)
end)

-- Timeout, instance, enable ---------------------------------------------

test("silent within SOCP_TIMEOUT: the last state again once a second, healthy", function()
  local _, ap, step = load()
  ap.push(struct(cases.flight))
  step()
  eq(#ap.calls, 1, "first hand-over")
  for _ = 1, 50 do
    step() -- up to 5.0 s after the message
  end
  eq(#ap.calls, 6, "again at 1, 2, 3, 4 and 5 s")
  for i = 2, 6 do
    for _, k in ipairs({ "healthy", "voltage", "current_amps", "consumed_mah",
        "capacity_remaining_pct", "idx" }) do
      eq(ap.calls[i][k], ap.calls[1][k], "the same state " .. i .. " " .. k)
    end
  end
  eq(texts_with(ap, "unhealthy"), 0, "nothing said")
end)

test("a socpilot restart (2.5 s silent, then messages) stays healthy", function()
  local _, ap, step = load()
  ap.push(struct(cases.flight))
  step()
  for _ = 1, 25 do
    step()
  end
  ap.push(struct(cases.flight))
  step()
  for _, c in ipairs(ap.calls) do
    eq(c.healthy, true, "healthy throughout")
    eq(c.current_amps == c.current_amps, true, "current known throughout")
  end
  eq(texts_with(ap, "unhealthy"), 0, "nothing said")
end)

test("no message for SOCP_TIMEOUT: unhealthy, once a second, then back", function()
  local _, ap, step = load()
  ap.push(struct(cases.flight))
  step()
  for _ = 1, 50 do
    step() -- up to 5.0 s after the message, held
  end
  eq(#ap.calls, 6, "held")
  step() -- 5.1 s
  eq(#ap.calls, 7, "timed out")
  local s = ap.calls[7]
  eq(s.healthy, false, "unhealthy")
  near(s.voltage, 15.25, 1e-9, "last voltage")
  is_nan(s.current_amps, "current unknown")
  eq(s.capacity_remaining_pct, 62, "SOC kept")
  eq(texts_with(ap, "battery 1 unhealthy, silent 5.0 s"), 1, "warned once")
  for _, t in ipairs(ap.texts) do
    eq(#t.text <= 50, true, "fits a STATUSTEXT: " .. t.text)
  end
  for _ = 1, 9 do
    step()
  end
  eq(#ap.calls, 7, "not more than once a second")
  step()
  eq(#ap.calls, 8, "again after a second")
  eq(texts_with(ap, "unhealthy, silent"), 1, "still warned once")
  ap.push(struct(cases.flight))
  step()
  eq(#ap.calls, 9, "data again")
  eq(ap.calls[9].healthy, true, "healthy again")
  eq(texts_with(ap, "BATTERY_STATUS back"), 1, "said so")
end)

test("SOCP_TIMEOUT is honoured", function()
  local _, ap, step = load({ SOCP_TIMEOUT = 1000 })
  ap.push(struct(cases.flight))
  step()
  for _ = 1, 10 do
    step()
  end
  eq(#ap.calls, 2, "held once within 1 s")
  eq(ap.calls[2].healthy, true, "healthy while held")
  step()
  eq(#ap.calls, 3, "after 1.1 s")
  eq(ap.calls[3].healthy, false, "unhealthy")
end)

test("SOCP_BATT = 2: second instance, its capacity, warns if not scripting", function()
  local _, ap, step = load({ SOCP_BATT = 2 })
  ap.push(struct(cases.flight))
  step()
  ap.push(struct(cases.flight))
  step()
  eq(#ap.calls, 2, "handed over")
  eq(ap.calls[1].idx, 1, "instance index 1")
  near(ap.calls[1].consumed_mah, 10000 * 0.38, 1e-9, "BATT2_CAPACITY")
  eq(texts_with(ap, "BATT2_MONITOR is not 29"), 1, "warned once")
end)

test("SOCP_ENABLE = 0: nothing handed over", function()
  local _, ap, step = load({ SOCP_ENABLE = 0 })
  ap.push(struct(cases.flight))
  step()
  eq(#ap.calls, 0, "disabled")
end)

test("announces the source once", function()
  local _, ap, step = load()
  for _ = 1, 3 do
    ap.push(struct(cases.flight))
    step()
  end
  eq(texts_with(ap, "battery 1 from 1/180"), 1, "announced once")
end)

-- Hover feed-forward ------------------------------------------------------

--- The script loaded with the vehicle's own hover value and learner off.
local function hover_env(params)
  local p = { MOT_THST_HOVER = 0.4, MOT_HOVER_LEARN = 0 }
  for k, v in pairs(params or {}) do
    p[k] = v
  end
  return load(p)
end

local function last_named(ap, name)
  local found
  for _, n in ipairs(ap.named) do
    if n.name == name then
      found = n
    end
  end
  return found
end

test("socpilot's hover frames decode", function()
  local T = load()
  for name, want in pairs({ hover = 0.45, hover_release = 0 }) do
    local c = cases[name]
    eq(c.msgid, 251, name .. " msgid")
    eq(c.compid, 191, name .. " from the onboard computer")
    local h, payload = T.split_message(struct(c))
    local n, v = T.decode_named_float(payload)
    eq(n, "SOCP_HOVER", name .. " name")
    near(v, want, 1e-6, name .. " value")
    eq(h.msgid, 251, name .. " header")
  end
end)

test("hover: set in RAM, never saved, bounded, the own value back on 0", function()
  local _, ap, step = hover_env()
  ap.push(struct(cases.hover), 251)
  step()
  near(ap.params.MOT_THST_HOVER, 0.45, 1e-6, "applied")
  ap.push(struct(cases.hover, { payload = string.pack("<I4fc10", 0, 0.9, "SOCP_HOVER") }), 251)
  step()
  near(ap.params.MOT_THST_HOVER, 0.6, 1e-6, "bounded to 1.5 x own")
  ap.push(struct(cases.hover_release), 251)
  step()
  eq(ap.params.MOT_THST_HOVER, 0.4, "own value back")
  eq(ap.saves, 0, "nothing saved")
  no_errors(ap)
end)

test("hover: socpilot silent for SOCP_TIMEOUT gives the own value back", function()
  local _, ap, step = hover_env()
  ap.push(struct(cases.hover), 251)
  step()
  near(ap.params.MOT_THST_HOVER, 0.45, 1e-6, "applied")
  for _ = 1, 49 do
    step()
  end
  near(ap.params.MOT_THST_HOVER, 0.45, 1e-6, "still applied within the timeout")
  step(200)
  eq(ap.params.MOT_THST_HOVER, 0.4, "own value back after the timeout")
  eq(ap.saves, 0, "nothing saved")
end)

test("hover: a disarm gives the own value back; disarmed nothing applies", function()
  local _, ap, step = hover_env()
  ap.push(struct(cases.hover), 251)
  step()
  ap.armed = false
  step()
  eq(ap.params.MOT_THST_HOVER, 0.4, "own value back on disarm")
  ap.push(struct(cases.hover), 251)
  step()
  eq(ap.params.MOT_THST_HOVER, 0.4, "not applied on the ground")
end)

test("hover: refused while MOT_HOVER_LEARN is on, or SOCP_HOVER = 0", function()
  local _, ap, step = hover_env({ MOT_HOVER_LEARN = 2 })
  ap.push(struct(cases.hover), 251)
  step()
  eq(ap.params.MOT_THST_HOVER, 0.4, "learning: refused")
  eq(texts_with(ap, "MOT_HOVER_LEARN 0"), 1, "said why")
  local _, ap2, step2 = hover_env({ SOCP_HOVER = 0 })
  ap2.push(struct(cases.hover), 251)
  step2()
  eq(ap2.params.MOT_THST_HOVER, 0.4, "SOCP_HOVER = 0: ignored")
end)

test("hover: a ground station's write becomes the own value", function()
  local _, ap, step = hover_env()
  ap.push(struct(cases.hover), 251)
  step()
  ap.params.MOT_THST_HOVER = 0.42
  ap.push(struct(cases.hover), 251)
  step()
  ap.push(struct(cases.hover_release), 251)
  step()
  near(ap.params.MOT_THST_HOVER, 0.42, 1e-6, "the station's value kept")
end)

test("hover: reported once a second as SOCP_HOVA; others' frames ignored", function()
  local _, ap, step = hover_env()
  for _ = 1, 20 do
    step()
  end
  local n = 0
  for _, x in ipairs(ap.named) do
    if x.name == "SOCP_HOVA" then
      n = n + 1
    end
  end
  assert(n >= 2 and n <= 3, "reports in 2 s: " .. n)
  near(last_named(ap, "SOCP_HOVA").value, 0.4, 1e-6, "the value flying")
  ap.push(struct(cases.hover, { compid = 1 }), 251)
  ap.push(struct(cases.hover, { sysid = 7 }), 251)
  step()
  eq(ap.params.MOT_THST_HOVER, 0.4, "not socpilot's: ignored")
end)

print(string.format("%d passed, %d failed", passed, failed))
os.exit(failed == 0 and 0 or 1)
