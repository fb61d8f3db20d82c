//! Pictures of results, so a user sees depth without other tools: a perceptual colour map
//! (turbo), colour bars with tick labels, a tiny bitmap font, and the contact sheet that
//! `dualbracket demo` and `depth` write (input frames, the three depth maps, credibility,
//! all-in-focus), and the interactive `report.html`. Pure pixel work on [`RgbImage`]s; the
//! caller writes the PNG.

pub mod colormap;
pub mod font;
pub mod html;
pub mod sheet;

pub use colormap::{colorize, turbo};
pub use html::{report_html, report_maps, ReportContext, ReportMaps, ReportPage};
pub use sheet::{contact_sheet, SheetInput};
