//! The [`WidgetLayer`] over the real libgphoto2, through the `gphoto2` crate (cargo feature
//! `gphoto2`; Debian: `apt-get install libgphoto2-dev libclang-dev pkg-config`).
//!
//! Every [`WidgetLayer::get_widget`] is one `gp_camera_get_single_config`, so each fetch is
//! a fresh libgphoto2 object; the object of the latest fetch of each name is kept, and
//! [`WidgetLayer::set_widget`] sets the value on that very object and sends it with
//! `gp_camera_set_single_config`. Widget texts are whatever libgphoto2 reports, translated
//! when it is localised: run with `LC_ALL=C` so the choice names are the English ones.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use gphoto2::camera::CameraEvent;
use gphoto2::error::ErrorKind;
use gphoto2::widget::Widget as GpWidget;
use gphoto2::{Camera, Context};

use super::{
    GpError, GpEvent, Widget, WidgetKind, WidgetLayer, GP_ERROR, GP_ERROR_BAD_PARAMETERS,
    GP_ERROR_CAMERA_BUSY, GP_ERROR_CAMERA_ERROR, GP_ERROR_IO, GP_ERROR_IO_USB_FIND,
    GP_ERROR_MODEL_NOT_FOUND, GP_ERROR_NOT_SUPPORTED, GP_ERROR_NO_SPACE, GP_ERROR_TIMEOUT,
};

/// The crate's error as a result code plus message.
fn gp_error(e: gphoto2::Error) -> GpError {
    let code = match e.kind() {
        ErrorKind::CameraBusy => GP_ERROR_CAMERA_BUSY,
        ErrorKind::BadParameters => GP_ERROR_BAD_PARAMETERS,
        ErrorKind::NotSupported => GP_ERROR_NOT_SUPPORTED,
        ErrorKind::CameraError => GP_ERROR_CAMERA_ERROR,
        ErrorKind::ModelNotFound => GP_ERROR_MODEL_NOT_FOUND,
        ErrorKind::NoSpace => GP_ERROR_NO_SPACE,
        ErrorKind::Timeout => GP_ERROR_TIMEOUT,
        ErrorKind::IoUsbFind | ErrorKind::IoUsbClaim => GP_ERROR_IO_USB_FIND,
        ErrorKind::Io | ErrorKind::IoRead | ErrorKind::IoWrite | ErrorKind::IoUpdate => GP_ERROR_IO,
        _ => GP_ERROR,
    };
    GpError::new(code, e.to_string())
}

/// A camera found by libgphoto2's autodetection.
pub struct RealWidgetLayer {
    // Kept alive for the camera's lifetime.
    _context: Context,
    camera: Camera,
    latest: HashMap<String, (u64, GpWidget)>,
    fetches: u64,
    clock: Instant,
}

impl RealWidgetLayer {
    /// Opens the first camera libgphoto2 detects.
    pub fn autodetect() -> Result<RealWidgetLayer, GpError> {
        let context = Context::new().map_err(gp_error)?;
        let camera = context.autodetect_camera().wait().map_err(|e| {
            let mut g = gp_error(e);
            g.message = format!(
                "{} (is the camera on, connected by USB, and not mounted by the desktop?)",
                g.message
            );
            g
        })?;
        Ok(RealWidgetLayer {
            _context: context,
            camera,
            latest: HashMap::new(),
            fetches: 0,
            clock: Instant::now(),
        })
    }
}

impl WidgetLayer for RealWidgetLayer {
    fn library_version(&self) -> String {
        gphoto2::library_version().unwrap_or("unknown").to_string()
    }

    fn model(&mut self) -> Result<String, GpError> {
        Ok(self.camera.abilities().model().into_owned())
    }

    fn summary(&mut self) -> Result<String, GpError> {
        self.camera.summary().map_err(gp_error)
    }

    fn get_widget(&mut self, name: &str) -> Result<Widget, GpError> {
        let w: GpWidget = self
            .camera
            .config_key::<GpWidget>(name)
            .wait()
            .map_err(|e| {
                let mut g = gp_error(e);
                g.message = format!("widget {name:?}: {}", g.message);
                g
            })?;
        let (kind, value, choices) = match &w {
            GpWidget::Group(_) => (WidgetKind::Section, String::new(), Vec::new()),
            GpWidget::Text(t) => (WidgetKind::Text, t.value(), Vec::new()),
            GpWidget::Range(r) => (WidgetKind::Range, format!("{}", r.value()), Vec::new()),
            GpWidget::Toggle(t) => (
                WidgetKind::Toggle,
                match t.toggled() {
                    Some(true) => "1".into(),
                    Some(false) => "0".into(),
                    None => "2".into(),
                },
                Vec::new(),
            ),
            GpWidget::Radio(r) => (WidgetKind::Radio, r.choice(), r.choices_iter().collect()),
            GpWidget::Button(_) => (WidgetKind::Button, String::new(), Vec::new()),
            GpWidget::Date(d) => (WidgetKind::Date, format!("{}", d.timestamp()), Vec::new()),
        };
        self.fetches += 1;
        self.latest.insert(name.to_string(), (self.fetches, w));
        Ok(Widget {
            name: name.to_string(),
            kind,
            value,
            choices,
            fetch: self.fetches,
        })
    }

    fn set_widget(&mut self, widget: &mut Widget, value: &str) -> Result<(), GpError> {
        if widget.value == value {
            return Ok(());
        }
        let Some((fetch, w)) = self.latest.get(&widget.name) else {
            return Err(GpError::new(
                GP_ERROR_BAD_PARAMETERS,
                format!("widget {:?} was never fetched", widget.name),
            ));
        };
        if *fetch != widget.fetch {
            return Err(GpError::new(
                GP_ERROR_BAD_PARAMETERS,
                format!(
                    "widget {:?}: a newer fetch replaced this object; fetch it again",
                    widget.name
                ),
            ));
        }
        let bad = |what: &str| {
            GpError::new(
                GP_ERROR_BAD_PARAMETERS,
                format!("widget {:?}: {value:?} is not a {what}", widget.name),
            )
        };
        match w {
            GpWidget::Radio(r) => r.set_choice(value).map_err(gp_error)?,
            GpWidget::Text(t) => t.set_value(value).map_err(gp_error)?,
            GpWidget::Toggle(t) => match value {
                "1" => t.set_toggled(true),
                "0" => t.set_toggled(false),
                _ => return Err(bad("toggle value (0 or 1)")),
            },
            GpWidget::Range(r) => r.set_value(value.parse::<f32>().map_err(|_| bad("number"))?),
            _ => {
                return Err(GpError::new(
                    GP_ERROR_NOT_SUPPORTED,
                    format!("widget {:?} cannot be set to a value", widget.name),
                ))
            }
        }
        self.camera.set_config(w).wait().map_err(gp_error)?;
        widget.value = value.to_string();
        Ok(())
    }

    fn wait_for_event(&mut self, timeout_ms: u32) -> Result<GpEvent, GpError> {
        let ev = self
            .camera
            .wait_event(Duration::from_millis(timeout_ms as u64))
            .wait()
            .map_err(gp_error)?;
        let split =
            |p: &gphoto2::file::CameraFilePath| (p.folder().into_owned(), p.name().into_owned());
        Ok(match ev {
            CameraEvent::Timeout => GpEvent::Timeout,
            CameraEvent::NewFile(p) => {
                let (folder, name) = split(&p);
                GpEvent::FileAdded { folder, name }
            }
            CameraEvent::NewFolder(p) => {
                let (folder, name) = split(&p);
                GpEvent::FolderAdded { folder, name }
            }
            CameraEvent::FileChanged(p) => {
                let (folder, name) = split(&p);
                GpEvent::FileChanged { folder, name }
            }
            CameraEvent::CaptureComplete => GpEvent::CaptureComplete,
            CameraEvent::Unknown(s) => GpEvent::Unknown(s),
        })
    }

    fn download(&mut self, folder: &str, name: &str) -> Result<Vec<u8>, GpError> {
        let file = self
            .camera
            .fs()
            .download(folder, name)
            .wait()
            .map_err(gp_error)?;
        let data = file.get_data(&self.camera).wait().map_err(gp_error)?;
        Ok(data.into_vec())
    }

    fn now_s(&self) -> f64 {
        self.clock.elapsed().as_secs_f64()
    }

    fn sleep_s(&mut self, seconds: f64) {
        if seconds > 0.0 && seconds.is_finite() {
            std::thread::sleep(Duration::from_secs_f64(seconds));
        }
    }
}
