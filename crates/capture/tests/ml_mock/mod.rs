//! A mock of the Magic Lantern Lua API (the parts `ml/dualbracket.lua` may use), backed by
//! the crate's `SimCamera`, so the script runs for real under an embedded Lua 5.3.
//!
//! Signatures and errors follow Magic Lantern's `modules/lua/lua_*.c`:
//! - `lens.focus(num_steps, step_size=2, wait=true, delay)` returns whether every step moved
//!   (false at the end stop); errors "lens.focus() only works in LiveView." and
//!   "lens.focus() requires autofocus enabled."; `lens.focus_distance`, `hyperfocal`,
//!   `dof_near`, `dof_far` are integers in mm (0 when the lens reports no distance),
//!   `lens.af`, `lens.name`, `lens.focal_length`, `lens.focus_pos` are read-only.
//! - `camera.aperture.value` sets the raw code round(16·log2 N + 8), which the body snaps to
//!   its nominal 1/3-stop values (reading returns the nominal f-number; outside the lens:
//!   "set 'camera.aperture.value' failed"); `camera.shutter.value` (s), `camera.iso.value`,
//!   `camera.mode` (see `MODE`), `camera.shoot(should_af=true)`. A shoot that would
//!   autofocus (no argument, `true`, or the pre-2020 `camera.shoot(64, false)`, whose 64 is
//!   now `should_af`) is counted and raised as an error: a dual bracketing must not refocus.
//!   There is no `camera.wait`.
//! - `lv.enabled`, `lv.running`, `lv.start()`, `lv.stop()`, `lv.wait(n)`; after a shot Live
//!   View is paused for 0.8 s of camera time (Canon's review), so `lens.focus` right after
//!   a shot fails as on the camera.
//! - `task.create(f)` (runs `f` at once), `menu.new{...}` (entries by name under
//!   `.submenu`, `value` defaulting to the first choice), `menu.close()`, `msleep(ms)`
//!   (advances the camera clock and delivers a scheduled key press to `event.keypress`),
//!   `display.notify_box(text, ms)`, `dryos.image_prefix`, `dryos.shooting_card.file_number`,
//!   `key.press`, `KEY`, `event`, and `io.open` redirected to a card folder.
//! - Magic Lantern's Lua uses 32-bit numbers: every integer argument outside i32 (or not an
//!   integer) is refused, as a 32-bit build cannot represent it.

#![allow(dead_code)]

use std::cell::RefCell;
use std::path::{Path, PathBuf};
use std::rc::Rc;

use dualbracket_capture::plan::CANON_APERTURES;
use dualbracket_capture::{Camera, FocusDirection, FocusOutcome, SimCamera};
use dualbracket_core::optics;
use mlua::{Function, Lua, MultiValue, RegistryKey, Table, Value};

pub const MODE_P: i64 = 0;
pub const MODE_TV: i64 = 1;
pub const MODE_AV: i64 = 2;
pub const MODE_M: i64 = 3;

/// One frame the mock camera wrote to the card.
#[derive(Clone, Debug, PartialEq)]
pub struct Shot {
    pub file: String,
    pub motor_units: u32,
    pub f_number: f64,
    pub exposure_time_s: f64,
}

/// What the mock camera is and did.
pub struct MlState {
    pub sim: SimCamera,
    pub card: PathBuf,
    pub mode: i64,
    pub lv_enabled: bool,
    pub lv_resume_at_s: f64,
    pub f_number: f64,
    pub shots: Vec<Shot>,
    pub autofocus_shots: u32,
    pub focus_calls: u32,
    pub notifications: Vec<String>,
    pub file_number: u32,
    /// Deliver a key press to `event.keypress` at the first `msleep` after this many shots.
    pub key_after_shots: Option<usize>,
    pub keys_delivered: u32,
    menus: Vec<RegistryKey>,
}

fn rt(msg: impl std::fmt::Display) -> mlua::Error {
    mlua::Error::runtime(msg)
}

/// An integer argument as a 32-bit Magic Lantern Lua sees it.
pub fn int32(v: &Value, what: &str) -> mlua::Result<i32> {
    let x = match v {
        Value::Integer(i) => *i as f64,
        Value::Number(n) => *n,
        other => {
            return Err(rt(format!(
                "bad argument {what} (number expected, got {})",
                other.type_name()
            )))
        }
    };
    if x.fract() != 0.0 || !x.is_finite() {
        return Err(rt(format!(
            "bad argument {what} (number has no integer representation)"
        )));
    }
    if x < i32::MIN as f64 || x > i32::MAX as f64 {
        return Err(rt(format!(
            "bad argument {what} ({x} does not fit Magic Lantern's 32-bit integers)"
        )));
    }
    Ok(x as i32)
}

fn number(v: &Value, what: &str) -> mlua::Result<f64> {
    match v {
        Value::Integer(i) => Ok(*i as f64),
        Value::Number(n) if n.is_finite() => Ok(*n),
        other => Err(rt(format!(
            "bad argument {what} (number expected, got {})",
            other.type_name()
        ))),
    }
}

/// `LUA_PARAM_BOOL_OPTIONAL`: absent = the default, else Lua truthiness.
fn truthy(v: Option<&Value>, default: bool) -> bool {
    match v {
        None | Some(Value::Nil) => default,
        Some(Value::Boolean(b)) => *b,
        Some(_) => true,
    }
}

impl MlState {
    fn now_s(&self) -> f64 {
        self.sim.now_s()
    }
    fn lv_running(&self) -> bool {
        self.lv_enabled && self.now_s() >= self.lv_resume_at_s
    }
    /// The lens's distance report in mm, 0 when it has none.
    fn focus_distance_mm(&mut self) -> i64 {
        match self.sim.focus_distance_m() {
            Ok(Some(d)) => (d * 1000.0).round() as i64,
            _ => 0,
        }
    }
    fn focal_length_mm(&self) -> f64 {
        self.sim.config.lens.focal_length_mm
    }
    fn hyperfocal_mm(&self) -> i64 {
        let h = optics::hyperfocal_m(
            self.focal_length_mm() * 1e-3,
            self.f_number,
            optics::COC_APS_C_M,
        );
        (h * 1000.0).round() as i64
    }
    /// Depth of field around the reported distance, mm (Magic Lantern's thin-lens formulas;
    /// far = 1 km for "infinity"); 0, 0 without a distance report.
    fn dof_mm(&mut self) -> (i64, i64) {
        let s = self.focus_distance_mm() as f64;
        if s <= 0.0 {
            return (0, 0);
        }
        let f = self.focal_length_mm();
        let h = self.hyperfocal_mm() as f64 + f;
        let near = s * (h - f) / (h + s - 2.0 * f);
        let far = if s < h {
            s * (h - f) / (h - s)
        } else {
            1_000_000.0
        };
        (near.round() as i64, far.round().min(1_000_000.0) as i64)
    }
}

/// The mock, its Lua state and the camera behind it.
pub struct MlMock {
    pub lua: Lua,
    pub state: Rc<RefCell<MlState>>,
}

pub fn script_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("ml/dualbracket.lua")
}

impl MlMock {
    /// A 600D in Av with Live View off, lens at AF, card at `card`.
    pub fn new(sim: SimCamera, card: &Path) -> MlMock {
        let f_number = sim.config.lens.widest_f_number;
        let state = Rc::new(RefCell::new(MlState {
            sim,
            card: card.to_path_buf(),
            mode: MODE_AV,
            lv_enabled: false,
            lv_resume_at_s: 0.0,
            f_number,
            shots: Vec::new(),
            autofocus_shots: 0,
            focus_calls: 0,
            notifications: Vec::new(),
            file_number: 0,
            key_after_shots: None,
            keys_delivered: 0,
            menus: Vec::new(),
        }));
        let lua = Lua::new();
        install(&lua, &state).expect("the mock API installs");
        MlMock { lua, state }
    }

    /// Runs `ml/dualbracket.lua` as Magic Lantern loads a script.
    pub fn load_script(&self) -> mlua::Result<()> {
        let text = std::fs::read_to_string(script_path()).expect("the script is readable");
        self.lua.load(&text).set_name("dualbracket.lua").exec()
    }

    /// The menu created with `name`.
    pub fn menu(&self, name: &str) -> Table {
        let st = self.state.borrow();
        for key in &st.menus {
            let t: Table = self.lua.registry_value(key).unwrap();
            if t.get::<String>("name").ok().as_deref() == Some(name) {
                return t;
            }
        }
        panic!("no menu {name:?}");
    }

    /// The submenu entry `entry` of menu `menu`.
    pub fn entry(&self, menu: &str, entry: &str) -> Table {
        let sub: Table = self.menu(menu).get("submenu").unwrap();
        sub.get::<Table>(entry)
            .unwrap_or_else(|_| panic!("no entry {entry:?} in {menu:?}"))
    }

    /// Sets an entry's value as the user would in the menu (checked against its choices or
    /// its min/max).
    pub fn set(&self, menu: &str, entry: &str, value: impl mlua::IntoLua) {
        let e = self.entry(menu, entry);
        let v = value.into_lua(&self.lua).unwrap();
        if let Ok(choices) = e.get::<Table>("choices") {
            let ok = choices
                .sequence_values::<Value>()
                .any(|c| c.ok().as_ref() == Some(&v));
            assert!(ok, "{entry}: {v:?} is not one of its choices");
        } else if let (Ok(min), Ok(max)) = (e.get::<i64>("min"), e.get::<i64>("max")) {
            let x = v.as_i64().expect("a number entry");
            assert!(
                (min..=max).contains(&x),
                "{entry}: {x} outside {min}..{max}"
            );
        }
        e.set("value", v).unwrap();
    }

    /// Selects an entry (Magic Lantern calls `select(this, delta)`).
    pub fn select(&self, menu: &str, entry: &str) -> mlua::Result<()> {
        let e = self.entry(menu, entry);
        let f: Function = e.get("select")?;
        f.call::<()>((e, 1))
    }

    /// The menu's warning text, if any.
    pub fn warning(&self, menu: &str) -> Option<String> {
        let m = self.menu(menu);
        let f: Function = m.get("warning").ok()?;
        f.call::<Option<String>>(m).unwrap()
    }

    pub fn notifications(&self) -> Vec<String> {
        self.state.borrow().notifications.clone()
    }

    pub fn shots(&self) -> Vec<Shot> {
        self.state.borrow().shots.clone()
    }
}

fn readonly_newindex(lua: &Lua, what: &'static str) -> mlua::Result<Function> {
    lua.create_function(move |_, (t, k, v): (Table, Value, Value)| {
        if let Value::String(s) = &k {
            let key = s.to_str()?.to_string();
            if !key.is_empty() && what.split(',').any(|f| f == key) {
                return Err(rt(format!("'{key}' is readonly!")));
            }
        }
        t.raw_set(k, v)
    })
}

fn install(lua: &Lua, state: &Rc<RefCell<MlState>>) -> mlua::Result<()> {
    let g = lua.globals();

    // Constants.
    let mode = lua.create_table()?;
    for (k, v) in [
        ("P", MODE_P),
        ("TV", MODE_TV),
        ("AV", MODE_AV),
        ("M", MODE_M),
        ("BULB", 4),
        ("MOVIE", 20),
    ] {
        mode.set(k, v)?;
    }
    g.set("MODE", mode)?;
    let keys = lua.create_table()?;
    for (k, v) in [("SET", 4), ("UP", 7), ("DOWN", 8), ("HALFSHUTTER", 40)] {
        keys.set(k, v)?;
    }
    g.set("KEY", keys)?;
    g.set("event", lua.create_table()?)?;

    // msleep: camera time passes; a scheduled key press arrives.
    let st = state.clone();
    g.set(
        "msleep",
        lua.create_function(move |lua, ms: Value| {
            let ms = int32(&ms, "#1 to 'msleep'")?;
            let deliver = {
                let mut s = st.borrow_mut();
                s.sim.sleep_s(ms.max(0) as f64 / 1000.0);
                match s.key_after_shots {
                    Some(n) if s.shots.len() >= n => {
                        s.key_after_shots = None;
                        s.keys_delivered += 1;
                        true
                    }
                    _ => false,
                }
            };
            if deliver {
                let event: Table = lua.globals().get("event")?;
                if let Ok(f) = event.get::<Function>("keypress") {
                    f.call::<Value>(4)?;
                }
            }
            Ok(())
        })?,
    )?;

    // task, display, menu.
    let task = lua.create_table()?;
    task.set(
        "create",
        lua.create_function(|_, f: Function| f.call::<()>(()))?,
    )?;
    g.set("task", task)?;
    let display = lua.create_table()?;
    let st = state.clone();
    display.set(
        "notify_box",
        lua.create_function(move |_, (text, timeout): (String, Option<Value>)| {
            if let Some(t) = timeout {
                int32(&t, "#2 to 'notify_box'")?;
            }
            st.borrow_mut().notifications.push(text);
            Ok(())
        })?,
    )?;
    g.set("display", display)?;
    let menu = lua.create_table()?;
    let st = state.clone();
    menu.set(
        "new",
        lua.create_function(move |lua, def: Table| {
            let by_name = lua.create_table()?;
            if let Ok(sub) = def.get::<Table>("submenu") {
                for entry in sub.sequence_values::<Table>() {
                    let entry = entry?;
                    if entry.get::<Value>("value")?.is_nil() {
                        if let Ok(choices) = entry.get::<Table>("choices") {
                            entry.set("value", choices.get::<Value>(1)?)?;
                        } else if let Ok(min) = entry.get::<i64>("min") {
                            entry.set("value", min)?;
                        }
                    }
                    by_name.set(entry.get::<String>("name")?, entry)?;
                }
            }
            def.set("submenu", by_name)?;
            let key = lua.create_registry_value(def.clone())?;
            st.borrow_mut().menus.push(key);
            Ok(def)
        })?,
    )?;
    menu.set("close", lua.create_function(|_, ()| Ok(()))?)?;
    menu.set("open", lua.create_function(|_, ()| Ok(()))?)?;
    g.set("menu", menu)?;
    let key = lua.create_table()?;
    key.set("last", 0)?;
    key.set("press", lua.create_function(|_, _k: Value| Ok(()))?)?;
    g.set("key", key)?;

    // lv.
    let lv = lua.create_table()?;
    let st = state.clone();
    lv.set(
        "start",
        lua.create_function(move |_, ()| {
            let mut s = st.borrow_mut();
            if !s.lv_enabled {
                s.lv_enabled = true;
                s.lv_resume_at_s = s.now_s() + 0.5;
                s.sim.start_live_view().map_err(rt)?;
            }
            Ok(())
        })?,
    )?;
    let st = state.clone();
    lv.set(
        "stop",
        lua.create_function(move |_, ()| {
            st.borrow_mut().lv_enabled = false;
            Ok(())
        })?,
    )?;
    let st = state.clone();
    lv.set(
        "wait",
        lua.create_function(move |_, n: Value| {
            let n = int32(&n, "#1 to 'wait'")?;
            let mut s = st.borrow_mut();
            if !s.lv_enabled {
                return Err(rt("lv.wait failed (LV stopped)"));
            }
            s.sim.sleep_s(n.max(0) as f64 / 30.0);
            Ok(())
        })?,
    )?;
    let lv_mt = lua.create_table()?;
    let st = state.clone();
    lv_mt.set(
        "__index",
        lua.create_function(move |_, (t, k): (Table, String)| {
            let s = st.borrow();
            Ok(match k.as_str() {
                "enabled" => Value::Boolean(s.lv_enabled),
                "running" => Value::Boolean(s.lv_running()),
                "paused" => Value::Boolean(false),
                "zoom" => Value::Integer(1),
                _ => t.raw_get(k)?,
            })
        })?,
    )?;
    lv.set_metatable(Some(lv_mt));
    g.set("lv", lv)?;

    // lens.
    let lens = lua.create_table()?;
    let st = state.clone();
    lens.set(
        "focus",
        lua.create_function(move |_, args: MultiValue| {
            let a: Vec<Value> = args.into_iter().collect();
            let n = int32(a.first().unwrap_or(&Value::Nil), "#1 to 'focus'")?;
            let step = match a.get(1) {
                None | Some(Value::Nil) => 2,
                Some(v) => int32(v, "#2 to 'focus'")?,
            };
            let _wait = truthy(a.get(2), true);
            if let Some(d) = a.get(3) {
                if !d.is_nil() {
                    int32(d, "#4 to 'focus'")?;
                }
            }
            let mut s = st.borrow_mut();
            if !s.lv_running() {
                return Err(rt("lens.focus() only works in LiveView."));
            }
            if !s.sim.config.body.af_switch {
                return Err(rt("lens.focus() requires autofocus enabled."));
            }
            if !(1..=3).contains(&step) {
                return Ok(false);
            }
            if n == 0 {
                return Ok(true);
            }
            let dir = if n > 0 {
                FocusDirection::Far
            } else {
                FocusDirection::Near
            };
            s.focus_calls += n.unsigned_abs();
            match s.sim.move_focus(dir, step as u8, n.unsigned_abs()) {
                Ok(FocusOutcome::Moved) => Ok(true),
                Ok(FocusOutcome::EndStop { .. }) => Ok(false),
                Err(e) => Err(rt(e)),
            }
        })?,
    )?;
    let lens_mt = lua.create_table()?;
    let st = state.clone();
    lens_mt.set(
        "__index",
        lua.create_function(move |lua, (t, k): (Table, String)| {
            let mut s = st.borrow_mut();
            Ok(match k.as_str() {
                "name" => Value::String(lua.create_string("EF-S18-55mm f/3.5-5.6 IS II")?),
                "focal_length" => Value::Integer(s.focal_length_mm().round() as i64),
                "focus_distance" => Value::Integer(s.focus_distance_mm()),
                "focus_pos" => Value::Integer(s.sim.motor_units() as i64),
                "hyperfocal" => Value::Integer(s.hyperfocal_mm()),
                "dof_near" => Value::Integer(s.dof_mm().0),
                "dof_far" => Value::Integer(s.dof_mm().1),
                "af" => Value::Boolean(s.sim.config.body.af_switch),
                "continuous_af" => Value::Boolean(false),
                _ => t.raw_get(k)?,
            })
        })?,
    )?;
    lens_mt.set(
        "__newindex",
        readonly_newindex(
            lua,
            "name,focal_length,focus_distance,hyperfocal,dof_near,dof_far,af,continuous_af",
        )?,
    )?;
    lens.set_metatable(Some(lens_mt));
    g.set("lens", lens)?;

    // camera.
    let camera = lua.create_table()?;
    let st = state.clone();
    camera.set(
        "shoot",
        lua.create_function(move |_, args: MultiValue| {
            let a: Vec<Value> = args.into_iter().collect();
            let should_af = truthy(a.first(), true);
            let mut s = st.borrow_mut();
            if should_af {
                s.autofocus_shots += 1;
                return Err(rt(format!(
                    "mock: camera.shoot({}) autofocuses (its first argument is should_af); \
                     a dual bracketing must call camera.shoot(false)",
                    a.iter()
                        .map(|v| format!("{v:?}"))
                        .collect::<Vec<_>>()
                        .join(", ")
                )));
            }
            let frame = s.sim.capture().map_err(rt)?;
            s.file_number += 1;
            let file = format!("IMG_{:04}.JPG", s.file_number);
            let dir = s.card.join("DCIM/100CANON");
            std::fs::create_dir_all(&dir).map_err(rt)?;
            std::fs::write(dir.join(&file), &frame.bytes).map_err(rt)?;
            let shot = Shot {
                file,
                motor_units: s.sim.motor_units(),
                f_number: s.f_number,
                exposure_time_s: frame.exposure_time_s.unwrap_or(0.0),
            };
            s.shots.push(shot);
            if s.lv_enabled {
                s.lv_resume_at_s = s.now_s() + 0.8;
            }
            Ok(0)
        })?,
    )?;
    camera.set("burst", lua.create_function(|_, _n: Value| Ok(()))?)?;

    let aperture = lua.create_table()?;
    let ap_mt = lua.create_table()?;
    let st = state.clone();
    ap_mt.set(
        "__index",
        lua.create_function(move |lua, (t, k): (Table, String)| {
            let s = st.borrow();
            let lens = &s.sim.config.lens;
            let raw = |n: f64| {
                CANON_APERTURES
                    .iter()
                    .find(|a| a.0 == n)
                    .map(|a| a.1 as i64)
            };
            Ok(match k.as_str() {
                "value" => Value::Number(s.f_number),
                "raw" => Value::Integer(raw(s.f_number).unwrap_or(0)),
                "apex" => Value::Number(2.0 * s.f_number.log2()),
                "min" | "max" => {
                    let n = if k == "min" {
                        lens.widest_f_number
                    } else {
                        lens.narrowest_f_number
                    };
                    let o = lua.create_table()?;
                    o.set("value", n)?;
                    o.set("raw", raw(n).unwrap_or(0))?;
                    Value::Table(o)
                }
                _ => t.raw_get(k)?,
            })
        })?,
    )?;
    let st = state.clone();
    ap_mt.set(
        "__newindex",
        lua.create_function(move |_, (t, k, v): (Table, String, Value)| {
            let mut s = st.borrow_mut();
            let raw = match k.as_str() {
                "value" => {
                    let n = number(&v, "'value'")?;
                    if n <= 0.0 {
                        return Err(rt("set 'camera.aperture.value' failed"));
                    }
                    (n.log2() * 16.0 + 8.0).round() as i64
                }
                "raw" => int32(&v, "'raw'")? as i64,
                _ => return t.raw_set(k, v),
            };
            // The body snaps the raw code to its nearest nominal value, inside the lens.
            let lens = s.sim.config.lens.clone();
            let nearest = CANON_APERTURES
                .iter()
                .filter(|a| {
                    a.0 >= lens.widest_f_number - 1e-9 && a.0 <= lens.narrowest_f_number + 1e-9
                })
                .min_by_key(|a| (a.1 as i64 - raw).abs());
            match nearest {
                Some(a) if (a.1 as i64 - raw).abs() <= 2 => {
                    let n = s.sim.set_aperture(a.0).map_err(rt)?;
                    s.f_number = n;
                    Ok(())
                }
                _ => Err(rt(format!("set 'camera.aperture.{k}' failed"))),
            }
        })?,
    )?;
    aperture.set_metatable(Some(ap_mt));

    let shutter = lua.create_table()?;
    let sh_mt = lua.create_table()?;
    let st = state.clone();
    sh_mt.set(
        "__index",
        lua.create_function(move |_, (t, k): (Table, String)| {
            let s = st.borrow();
            // Av: the body meters; the simulator's exposure, to 4 significant digits.
            let e = s.sim.config.timing.exposure_s(s.f_number);
            let e = (e * 1e4).round() / 1e4;
            Ok(match k.as_str() {
                "value" => Value::Number(e),
                "ms" => Value::Integer((e * 1000.0).round() as i64),
                _ => t.raw_get(k)?,
            })
        })?,
    )?;
    shutter.set_metatable(Some(sh_mt));
    let iso = lua.create_table()?;
    let iso_mt = lua.create_table()?;
    iso_mt.set(
        "__index",
        lua.create_function(|_, (t, k): (Table, String)| {
            Ok(match k.as_str() {
                "value" => Value::Integer(100),
                "raw" => Value::Integer(72),
                _ => t.raw_get(k)?,
            })
        })?,
    )?;
    iso.set_metatable(Some(iso_mt));

    let cam_mt = lua.create_table()?;
    let st = state.clone();
    let objects = lua.create_table()?;
    objects.set("aperture", aperture)?;
    objects.set("shutter", shutter)?;
    objects.set("iso", iso)?;
    cam_mt.set(
        "__index",
        lua.create_function(move |lua, (t, k): (Table, String)| {
            let s = st.borrow();
            Ok(match k.as_str() {
                "aperture" | "shutter" | "iso" => objects.get::<Value>(k)?,
                "mode" => Value::Integer(s.mode),
                "model" => Value::String(lua.create_string("Canon EOS 600D")?),
                "model_short" => Value::String(lua.create_string("600D")?),
                _ => t.raw_get(k)?,
            })
        })?,
    )?;
    cam_mt.set(
        "__newindex",
        readonly_newindex(
            lua,
            "model,firmware,mode,metering_mode,drive_mode,temperature,state",
        )?,
    )?;
    camera.set_metatable(Some(cam_mt));
    g.set("camera", camera)?;

    // dryos: the card's file numbering.
    let dryos = lua.create_table()?;
    dryos.set("image_prefix", "IMG_")?;
    let card = lua.create_table()?;
    let card_mt = lua.create_table()?;
    let st = state.clone();
    card_mt.set(
        "__index",
        lua.create_function(move |_, (t, k): (Table, String)| {
            Ok(match k.as_str() {
                "file_number" => Value::Integer(st.borrow().file_number as i64),
                "drive_letter" => Value::Integer(2),
                _ => t.raw_get(k)?,
            })
        })?,
    )?;
    card.set_metatable(Some(card_mt));
    dryos.set("shooting_card", card)?;
    g.set("dryos", dryos)?;

    // io.open on the card: "ML/LOGS/X.CSV" and "B:/ML/LOGS/X.CSV" both land in the folder.
    let io: Table = g.get("io")?;
    let real_open: Function = io.get("open")?;
    let root = state.borrow().card.clone();
    io.set(
        "open",
        lua.create_function(move |_, (path, mode): (String, Option<String>)| {
            let rel = path
                .strip_prefix("B:/")
                .or_else(|| path.strip_prefix("A:/"))
                .unwrap_or(&path)
                .trim_start_matches('/');
            let full = root.join(rel);
            if let Some(parent) = full.parent() {
                std::fs::create_dir_all(parent).map_err(rt)?;
            }
            real_open.call::<MultiValue>((
                full.to_string_lossy().into_owned(),
                mode.unwrap_or_else(|| "r".into()),
            ))
        })?,
    )?;

    Ok(())
}
