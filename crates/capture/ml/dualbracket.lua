-- Dual bracketing for Magic Lantern (Canon EOS 600D and other ML bodies), after the
-- thesis module (section 3.1.3) with its further-work items.
--
-- For each focus step a full aperture bracketing is shot, then a pause and one focus step,
-- from the nearest focus distance until the hyperfocal distance (lens.hyperfocal, when the
-- lens reports it) or the far end stop (lens.focus returns false), or a chosen number of
-- steps. Needs Av mode, the lens switch at AF (ML drives the motor) and Live View (turned
-- on here). Releases never autofocus: camera.shoot(false) -- never the pre-2020
-- camera.shoot(64, false) form, which autofocuses on current builds. Every frame is logged
-- to ML/LOGS/DUALBRK.CSV on the card (focus index, motor position, focus distance, DOF
-- near/far, hyperfocal distance, f-number, shutter, ISO, focal length, file name; one header
-- line per file); `dualbracket import-ml` turns that CSV plus the images into bracket.json.
-- The stop test uses the hyperfocal distance at the widest f-number of the bracket (the one
-- with the farthest hyperfocal distance), as the planner does. Magic Lantern's Lua uses
-- 32-bit numbers: everything here stays small integers or single-precision floats.
-- Install: copy to ML/SCRIPTS/ on the card and load it in the Scripts menu; the entries
-- appear under Shoot > Dual bracketing (docs/capture.md). Press any key while it runs to
-- stop after the current frame.

local COMPLETE = { 3.5, 4.5, 5.6, 6.3, 8, 10, 13, 14, 18, 22 }
local HALF = { 3.5, 5.6, 9, 14, 22 }
-- Explicit f-number lists the user can pick (the further-work "exact f-numbers").
local LISTS = {
    ["3.5 8 22"] = { 3.5, 8, 22 },
    ["3.5 5.6 8 11 16 22"] = { 3.5, 5.6, 8, 11, 16, 22 },
    ["4 5.6 8 11"] = { 4, 5.6, 8, 11 },
    ["5.6 8 11 16"] = { 5.6, 8, 11, 16 },
}
local LIST_NAMES = { "3.5 8 22", "3.5 5.6 8 11 16 22", "4 5.6 8 11", "5.6 8 11 16" }
local LOG_PATH = "ML/LOGS/DUALBRK.CSV"
local MAX_HOMING_CALLS = 500

local running = false
local abort = false

local dual_menu = menu.new
{
    parent = "Shoot",
    name = "Dual bracketing",
    help = "Focus x aperture bracketing for depth maps.",
    help2 = "Needs Av mode, lens at AF, Live View.",
    submenu =
    {
        {
            name = "Start bracketing",
            help = "Drive focus to the nearest distance, then bracket.",
            select = function(this)
                if not running then task.create(dual_bracketing) end
            end,
        },
        {
            name = "Step size",
            help = "lens.focus step size: 1 finest (many frames) .. 3 coarsest.",
            min = 1,
            max = 3,
            value = 2,
        },
        {
            name = "Aperture bracket range",
            help = "complete: 10 f-numbers, half: 5, list: the f-number list below.",
            choices = { "complete", "half", "list" },
        },
        {
            name = "f-number list",
            help = "Used when the aperture bracket range is 'list'.",
            choices = LIST_NAMES,
        },
        {
            name = "Focus steps",
            help = "0 = until the hyperfocal distance or the end stop.",
            min = 0,
            max = 200,
            value = 0,
        },
        {
            name = "Motor steps per shot",
            help = "lens.focus calls between two focus steps.",
            min = 1,
            max = 50,
            value = 1,
        },
        {
            name = "Settle delay",
            help = "Pause in ms after each focus move; Live View state needs time.",
            min = 0,
            max = 5000,
            value = 500,
        },
        {
            name = "Return to start",
            help = "Drive focus back to the nearest distance when done.",
            choices = { "ON", "OFF" },
        },
        {
            name = "Write CSV log",
            help = "One line per frame in " .. LOG_PATH,
            choices = { "ON", "OFF" },
        },
    },
    update = function(this)
        if running then return "running" end
    end,
    warning = function(this)
        if camera.mode ~= MODE.AV then return "Set the mode dial to Av." end
        if not lens.af then return "Set the lens switch to AF." end
    end,
}

local function setting(name)
    return dual_menu.submenu[name].value
end

local function f_numbers()
    local range = setting("Aperture bracket range")
    if range == "half" then return HALF end
    if range == "list" then return LISTS[setting("f-number list")] end
    return COMPLETE
end

-- Preconditions with the errors the body would give.
local function check()
    if camera.mode ~= MODE.AV then return "camera is not in Av mode" end
    if not lens.af then return "lens is in MF: set the lens switch to AF" end
    if lens.name == nil or lens.name == "" then return "no lens reported" end
    return nil
end

local function ensure_live_view()
    if not lv.enabled then
        lv.start()
        msleep(2000)
    end
    -- After a picture Live View takes a moment to report running again (thesis 3.1.3).
    local tries = 0
    while not lv.running and tries < 50 do
        msleep(100)
        tries = tries + 1
    end
    return lv.running
end

-- One lens.focus call; true while the motor moves, false at the end stop.
local function focus_call(direction, step_size)
    if not ensure_live_view() then return false end
    return lens.focus(direction, step_size, true)
end

-- Drives focus to the nearest distance: negative steps until the end stop.
local function home()
    local calls = 0
    while calls < MAX_HOMING_CALLS do
        if not focus_call(-1, 3) then return true end
        calls = calls + 1
    end
    return false
end

local function file_name()
    local ok, name = pcall(function()
        return string.format("%s%04d.JPG", dryos.image_prefix, dryos.shooting_card.file_number)
    end)
    if ok then return name end
    return ""
end

local function num(x)
    if x == nil then return "" end
    return tostring(x)
end

local function open_log()
    if setting("Write CSV log") ~= "ON" then return nil end
    local f = io.open(LOG_PATH, "a")
    -- The header only starts a new file: later runs append their rows below it.
    if f ~= nil and f:seek("end") == 0 then
        f:write("focus_index,aperture_index,motor_position,focus_distance_mm,dof_near_mm,"
            .. "dof_far_mm,hyperfocal_mm,f_number,shutter_s,iso,focal_length_mm,file\n")
    end
    return f
end

function dual_bracketing()
    running = true
    abort = false
    menu.close()
    local problem = check()
    if problem ~= nil then
        display.notify_box("Dual bracketing: " .. problem, 4000)
        running = false
        return
    end
    if not ensure_live_view() then
        display.notify_box("Dual bracketing: not in Live View", 4000)
        running = false
        return
    end
    local stops = f_numbers()
    local step_size = setting("Step size")
    local per_shot = setting("Motor steps per shot")
    local max_steps = setting("Focus steps")
    local settle = setting("Settle delay")
    if not home() then
        display.notify_box("Dual bracketing: no near end stop found", 4000)
        running = false
        return
    end
    msleep(settle)
    local log = open_log()
    local k = 0
    local position = 0
    local shots = 0
    local reason = "done"
    while true do
        local hyperfocal = nil
        local distance = nil
        for a = 1, #stops do
            if abort then break end
            camera.aperture.value = stops[a]
            msleep(100)
            -- Read back: the body snaps to its own 1/3-stop values.
            local f = camera.aperture.value
            -- Distances are only updated in Live View: read them before the release.
            local d, near, far, h = lens.focus_distance, lens.dof_near, lens.dof_far, lens.hyperfocal
            if a == 1 then hyperfocal, distance = h, d end
            -- false = no autofocus; it returns once the picture is taken.
            camera.shoot(false)
            shots = shots + 1
            if log ~= nil then
                log:write(string.format("%d,%d,%d,%s,%s,%s,%s,%s,%s,%s,%s,%s\n",
                    k, a - 1, position, num(d), num(near), num(far), num(h), num(f),
                    num(camera.shutter.value), num(camera.iso.value), num(lens.focal_length),
                    file_name()))
            end
        end
        if abort then reason = "stopped by a key"; break end
        k = k + 1
        if max_steps > 0 and k >= max_steps then break end
        if max_steps == 0 and hyperfocal ~= nil and hyperfocal > 0
            and distance ~= nil and distance >= hyperfocal then
            reason = "hyperfocal distance"
            break
        end
        msleep(settle)
        local moved = true
        for i = 1, per_shot do
            if not focus_call(1, step_size) then moved = false; break end
        end
        if not moved then reason = "end stop"; break end
        position = position + per_shot
        msleep(settle)
    end
    if log ~= nil then log:close() end
    if setting("Return to start") == "ON" then home() end
    display.notify_box(string.format("Dual bracketing: %d frames, %d focus steps (%s)",
        shots, k, reason), 5000)
    running = false
end

-- Any key stops the bracketing after the current frame; the key is swallowed.
event.keypress = function(key)
    if running and key ~= 0 then
        abort = true
        return false
    end
    return true
end
