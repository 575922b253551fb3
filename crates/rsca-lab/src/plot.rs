//! (temporary stub; replaced by the plotting module)
#![allow(missing_docs)]
use std::path::Path;
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct PlotError(pub String);
pub struct Band { pub label: String, pub x: Vec<f64>, pub mean: Vec<f64>, pub sem: Vec<f64> }
pub fn hysteresis_loop_png(_p: &Path, _t: &str, _x: &str, _l: &Band, _u: &Band, _a: Option<f64>) -> Result<(), PlotError> { Ok(()) }
pub fn lines_png(_p: &Path, _t: &str, _x: &str, _y: &str, _s: &[Band], _r: Option<(f64, f64)>) -> Result<(), PlotError> { Ok(()) }
pub fn trace_png(_p: &Path, _t: &str, _x: &str, _y: &str, _s: &[(String, Vec<f64>)], _h: &[(String, f64)]) -> Result<(), PlotError> { Ok(()) }
