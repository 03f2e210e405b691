--[[
A small mock of the ArduPilot scripting API that socpilot_battery.lua uses,
checked against ArduPilot's bindings where a slip would fail on a vehicle:

- param:add_table / add_param / get (get returns nil for an unknown name)
- mavlink:init / register_rx_msgid / receive_chan; receive_chan raises
  before init, like the binding, and returns msg, chan, uint32 timestamp
- BattMonitorScript_State(): the C++ struct's defaults (floats NaN,
  capacity_remaining_pct 255, cycle_count 65535) and setters that reject
  what the binding rejects: a non-integer or out-of-range integer field,
  a cell index outside 0..31, a non-number float, a non-boolean healthy
- battery:handle_scripting(idx, state): false unless BATTn_MONITOR = 29
- gcs:send_text, gcs:send_named_float, millis():toint()
- param:set (RAM only) and param:set_and_save (counted in ap.saves, as a
  write to storage); arming:is_armed() reads ap.armed

new_env(params) returns the environment to load the script in and a
handle `ap` to drive it: ap.push(msg), ap.advance(ms), ap.calls (every
handle_scripting call, copied), ap.texts (every send_text).
]]

local M = {}

local UINT32 = 4294967296

local function is_integer(x)
  return math.type(x) == "integer" or (math.type(x) == "float" and x == math.floor(x))
end

local function check_int(name, x, lo, hi)
  if not is_integer(x) or x < lo or x > hi then
    error(string.format("bad argument to %s: %s not an integer in %d..%d",
      name, tostring(x), lo, hi), 3)
  end
end

local function check_number(name, x)
  if type(x) ~= "number" then
    error(string.format("bad argument to %s: number expected, got %s", name, type(x)), 3)
  end
end

--- A BattMonitorScript_State userdata stand-in.
local function new_state()
  local v = {
    voltage = 0.0, healthy = false, cell_count = 0,
    capacity_remaining_pct = 255, cycle_count = 65535,
    current_amps = 0 / 0, consumed_mah = 0 / 0, consumed_wh = 0 / 0,
    temperature = 0 / 0, cell_voltages = {},
  }
  for i = 0, 31 do
    v.cell_voltages[i] = 0
  end
  local st = { _v = v }
  function st:voltage(x) check_number("voltage", x); self._v.voltage = x end
  function st:healthy(x)
    if type(x) ~= "boolean" then error("bad argument to healthy: boolean expected", 2) end
    self._v.healthy = x
  end
  function st:cell_count(x) check_int("cell_count", x, 0, 255); self._v.cell_count = x end
  function st:capacity_remaining_pct(x)
    check_int("capacity_remaining_pct", x, 0, 255); self._v.capacity_remaining_pct = x
  end
  function st:cycle_count(x) check_int("cycle_count", x, 0, 65535); self._v.cycle_count = x end
  function st:cell_voltages(i, x)
    check_int("cell_voltages index", i, 0, 31)
    check_int("cell_voltages", x, 0, 65535)
    self._v.cell_voltages[i] = x
  end
  for _, name in ipairs({ "current_amps", "consumed_mah", "consumed_wh", "temperature" }) do
    st[name] = function(self, x) check_number(name, x); self._v[name] = x end
  end
  return st
end

local function copy_state(st)
  local v = st._v
  local c = {}
  for k, x in pairs(v) do
    c[k] = x
  end
  c.cell_voltages = {}
  for i = 0, 31 do
    c.cell_voltages[i] = v.cell_voltages[i]
  end
  return c
end

function M.new_env(params)
  local ap = { now_ms = 0, queue = {}, calls = {}, texts = {}, params = {},
    tables = {}, rx_ids = {}, initialised = false, saves = 0, sets = {},
    named = {}, armed = true, stored = {} }
  local defaults = {
    SYSID_THISMAV = 1,
    BATT_MONITOR = 29, BATT_CAPACITY = 5000,
    BATT2_MONITOR = 0, BATT2_CAPACITY = 10000,
  }
  for k, x in pairs(defaults) do
    ap.params[k] = x
  end
  for k, x in pairs(params or {}) do
    ap.params[k] = x
  end

  local env = setmetatable({}, { __index = _G })

  env.param = {}
  function env.param:add_table(key, prefix, n)
    check_int("add_table key", key, 0, 200)
    check_int("add_table size", n, 1, 63)
    if ap.tables[key] and ap.tables[key].prefix ~= prefix then
      return false
    end
    ap.tables[key] = { prefix = prefix, n = n }
    return true
  end
  function env.param:add_param(key, idx, name, default)
    local t = ap.tables[key]
    if not t or idx < 1 or idx > t.n then
      return false
    end
    local full = t.prefix .. name
    if #full > 16 then
      return false
    end
    if ap.params[full] == nil then
      ap.params[full] = default
    end
    return true
  end
  function env.param:get(name)
    return ap.params[name]
  end
  function env.param:set(name, value)
    check_number("param:set value", value)
    if ap.params[name] == nil then
      return false
    end
    ap.params[name] = value
    table.insert(ap.sets, { name = name, value = value, at_ms = ap.now_ms })
    return true
  end
  function env.param:set_and_save(name, value)
    if not env.param:set(name, value) then
      return false
    end
    ap.saves = ap.saves + 1
    ap.stored[name] = value
    return true
  end

  env.arming = {}
  function env.arming:is_armed()
    return ap.armed
  end

  env.mavlink = {}
  function env.mavlink:init(depth, n)
    check_int("init depth", depth, 0, 25)
    check_int("init msgs", n, 0, 25)
    ap.initialised = true
    ap.depth = depth
  end
  function env.mavlink:register_rx_msgid(id)
    if not ap.initialised then error("RX not initialized", 2) end
    ap.rx_ids[id] = true
    return true
  end
  function env.mavlink:receive_chan()
    if not ap.initialised then error("RX not initialized", 2) end
    local m = table.remove(ap.queue, 1)
    if m == nil then
      return
    end
    return m, 0, { toint = function() return ap.now_ms end }
  end

  env.BattMonitorScript_State = new_state

  env.battery = {}
  function env.battery:handle_scripting(idx, st)
    check_int("handle_scripting idx", idx, 0, 15)
    assert(type(st) == "table" and st._v, "handle_scripting needs a BattMonitorScript_State")
    local c = copy_state(st)
    c.idx = idx
    c.at_ms = ap.now_ms
    table.insert(ap.calls, c)
    local prefix = idx == 0 and "BATT_" or string.format("BATT%d_", idx + 1)
    return ap.params[prefix .. "MONITOR"] == 29
  end

  env.gcs = {}
  function env.gcs:send_text(sev, text)
    check_int("send_text severity", sev, 0, 7)
    table.insert(ap.texts, { sev = sev, text = text })
  end

  function env.gcs:send_named_float(name, value)
    assert(type(name) == "string" and #name <= 10, "send_named_float name")
    check_number("send_named_float value", value)
    table.insert(ap.named, { name = name, value = value, at_ms = ap.now_ms })
  end

  env.millis = function()
    return { toint = function() return ap.now_ms % UINT32 end }
  end

  --- Queues a message for receive_chan if its id was registered (ArduPilot
  --- forwards registered ids only, but the queue is shared by all scripts,
  --- so any registered id may arrive) and the queue has room (ArduPilot
  --- drops what does not fit).
  function ap.push(msg, msgid)
    if ap.rx_ids[msgid or 147] and #ap.queue < (ap.depth or 0) then
      table.insert(ap.queue, msg)
    end
  end
  function ap.advance(ms)
    ap.now_ms = ap.now_ms + ms
  end

  return env, ap
end

return M
