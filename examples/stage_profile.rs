//! Thread-CPU time of the threshold and border-following stages on one image, per threshold
//! window of the default pipeline, the minimum over the repetitions (development aid): `cargo run --release --example stage_profile -- IMAGE... [--reps N]`.
use markerloc::detect::contours::{BorderFilter, Contours, DEFAULT_SLACK};
use markerloc::detect::decimate;
use markerloc::detect::threshold::Threshold;
use markerloc::image::io::load_gray;
use markerloc::image::ImageView;

fn cpu_ms() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: valid timespec.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 * 1e3 + ts.tv_nsec as f64 * 1e-6
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let reps = match args.iter().position(|a| a == "--reps") {
        Some(k) => args.get(k + 1).map_or(Ok(10), |s| s.parse())?,
        None => 10,
    };
    let skip = |k: usize| k > 0 && args[k - 1] == "--reps";
    for (k, path) in args.iter().enumerate() {
        if path == "--reps" || skip(k) {
            continue;
        }
        let img = load_gray(std::path::Path::new(path))?;
        let v = img.view()?;
        let side = img.width().max(img.height()) as f64;
        let filter = BorderFilter {
            min_len: (0.03 * side) as usize,
            max_len: (4.0 * side) as usize,
            holes: false,
            slack: DEFAULT_SLACK,
        };
        let cval: f64 = std::env::var("ML_C")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(7.0);
        let mut th = Threshold::default();
        let mut cont = Contours::default();
        let mut half = Vec::new();
        let (hw, hh) = decimate::half(v, &mut half);
        let hv = ImageView::from_packed(&half, hw, hh)?;
        // The default pipeline: window 5 at full resolution, 15 and 25 as 7 and 13 at half.
        for (src, win, scale) in [(v, 5usize, 1usize), (hv, 7, 2), (hv, 13, 2)] {
            let f = BorderFilter {
                min_len: filter.min_len.div_ceil(scale),
                max_len: filter.max_len / scale,
                ..filter
            };
            let (mut t_thr, mut t_all) = (f64::INFINITY, f64::INFINITY);
            for _ in 0..reps {
                let c0 = cpu_ms();
                th.run(src, win, cval, None);
                t_thr = t_thr.min(cpu_ms() - c0);
                let c0 = cpu_ms();
                cont.find(th.run(src, win, cval, None), &f);
                t_all = t_all.min(cpu_ms() - c0);
            }
            let st = cont.stats;
            println!(
                "{path} 1/{scale} win {win}: threshold {:.3} ms, borders {:.3} ms; followed {} ({} points; holes {} ({})), kept {} ({} points)",
                t_thr,
                t_all - t_thr,
                st.borders,
                st.points,
                st.hole_borders,
                st.hole_points,
                cont.contours.len(),
                cont.points.len()
            );
        }
    }
    Ok(())
}
