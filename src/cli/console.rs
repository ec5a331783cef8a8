//! `run --http ADDR` / `[http] listen`: start the live console (docs/CONSOLE.md) for a built
//! pipeline. Kept out of run.rs so the run command only builds the tap and adds it to its sinks.

use markerloc::config::Config;
use markerloc::pipeline::Pipeline;
use std::path::PathBuf;

/// What the console is started with besides the pipeline (only the address is read in a
/// build without the `console` feature, to say that it is missing).
#[cfg_attr(not(feature = "console"), allow(dead_code))]
pub struct Context {
    /// `--http` (wins) or the config's `[http] listen`.
    pub listen: Option<String>,
    pub config_file: Option<PathBuf>,
    pub source: String,
    pub outputs: Vec<String>,
    pub recording_dir: Option<PathBuf>,
    /// The source's and sinks' fault counters (camera, serial ports).
    pub devices: Vec<std::sync::Arc<markerloc::fault::DeviceHealth>>,
}

#[cfg(feature = "console")]
pub type Running = markerloc::console::Console;

#[cfg(not(feature = "console"))]
pub struct Running;

/// The running console, or None when no address is given.
#[cfg(feature = "console")]
pub fn start(cfg: &Config, pipe: &Pipeline, ctx: Context) -> anyhow::Result<Option<Running>> {
    use markerloc::console::{Console, ConsoleInfo};
    let Some(listen) = ctx.listen.or(cfg.http.listen.clone()) else {
        return Ok(None);
    };
    let mut opts = cfg.http.options(listen)?;
    opts.recording_dir = ctx.recording_dir;
    opts.devices = ctx.devices;
    let info = ConsoleInfo::of(
        &pipe.detector,
        &pipe.camera,
        &pipe.localiser,
        pipe.tracker.params(),
        ctx.source,
        ctx.outputs,
        ctx.config_file,
    );
    let console = Console::start(opts, info)?;
    if let Some(a) = console.local_addr() {
        eprintln!("markerloc: console on http://{a}/");
    }
    Ok(Some(console))
}

#[cfg(not(feature = "console"))]
pub fn start(cfg: &Config, _pipe: &Pipeline, ctx: Context) -> anyhow::Result<Option<Running>> {
    match ctx.listen.or(cfg.http.listen.clone()) {
        Some(a) => anyhow::bail!(
            "--http {a}: this markerloc was built without the `console` feature; rebuild with it"
        ),
        None => Ok(None),
    }
}

/// The calibration page of `calibrate --camera SOURCE --http ADDR` (docs/CONSOLE.md), or
/// nothing: every call is a no-op without `--http`.
#[derive(Default)]
pub struct CalibPage {
    #[cfg(feature = "console")]
    page: Option<markerloc::console::calib::CalibConsole>,
}

/// What the calibration page shows about the run.
#[cfg_attr(not(feature = "console"), allow(dead_code))]
pub struct CalibContext {
    pub listen: Option<String>,
    pub target: String,
    pub source: String,
    pub views_wanted: usize,
    pub output: PathBuf,
}

impl CalibPage {
    #[cfg(feature = "console")]
    pub fn start(ctx: CalibContext) -> anyhow::Result<Self> {
        use markerloc::console::calib::{CalibAbout, CalibConsole};
        let Some(listen) = ctx.listen else {
            return Ok(Self::default());
        };
        let about = CalibAbout {
            target: ctx.target,
            source: ctx.source,
            views_wanted: ctx.views_wanted,
            output: ctx.output.display().to_string(),
        };
        let page = CalibConsole::start(&listen, about)?;
        if let Some(a) = page.local_addr() {
            eprintln!("calibrate: calibration page on http://{a}/");
        }
        Ok(Self { page: Some(page) })
    }

    #[cfg(not(feature = "console"))]
    pub fn start(ctx: CalibContext) -> anyhow::Result<Self> {
        match ctx.listen {
            Some(a) => anyhow::bail!(
                "--http {a}: this markerloc was built without the `console` feature; rebuild with it"
            ),
            None => Ok(Self::default()),
        }
    }

    pub fn is_on(&self) -> bool {
        #[cfg(feature = "console")]
        return self.page.is_some();
        #[cfg(not(feature = "console"))]
        false
    }

    /// One frame, its board corners, the verdict in words, and whether it became a view.
    pub fn offer(
        &self,
        _seq: u64,
        _img: markerloc::image::ImageView<'_>,
        _view: &markerloc::calib::View,
        _verdict: &str,
        _taken: bool,
    ) {
        #[cfg(feature = "console")]
        if let Some(p) = &self.page {
            p.offer(_seq, _img, _view, _verdict, _taken);
        }
    }

    /// The page's "calibrate now" was pressed.
    pub fn finish_requested(&self) -> bool {
        #[cfg(feature = "console")]
        return self.page.as_ref().is_some_and(|p| p.finish_requested());
        #[cfg(not(feature = "console"))]
        false
    }

    pub fn calibrating(&self) {
        #[cfg(feature = "console")]
        if let Some(p) = &self.page {
            p.calibrating();
        }
    }

    /// The outcome: the printed summary, or why it failed.
    pub fn result(&self, _r: &anyhow::Result<serde_json::Value>) {
        #[cfg(feature = "console")]
        if let Some(p) = &self.page {
            match _r {
                Ok(v) => p.done(v.clone()),
                Err(e) => p.failed(format!("{e:#}")),
            }
        }
    }
}
