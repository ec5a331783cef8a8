//! Thread-CPU time of the threshold and border-following stages on one image, per threshold
//! window, the minimum over the repetitions (development aid): `cargo run --release --example stage_profile -- IMAGE... [--reps N]`.
use markerloc::detect::contours::{BorderFilter, Contours, DEFAULT_SLACK};
use markerloc::detect::threshold::Threshold;
use markerloc::image::io::load_gray;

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
        let mut th = Threshold::default();
        let mut cont = Contours::default();
        for win in [3usize, 5, 13, 23] {
            let (mut t_thr, mut t_all) = (f64::INFINITY, f64::INFINITY);
            for _ in 0..reps {
                th.prepare(v, 23);
                let c0 = cpu_ms();
                th.run(v, win, 7.0, None);
                t_thr = t_thr.min(cpu_ms() - c0);
                let c0 = cpu_ms();
                cont.find(th.run(v, win, 7.0, None), &filter);
                t_all = t_all.min(cpu_ms() - c0);
            }
            println!(
                "{path} win {win}: threshold {:.3} ms, borders {:.3} ms; kept {} ({} points)",
                t_thr,
                t_all - t_thr,
                cont.contours.len(),
                cont.points.len()
            );
        }
    }
    Ok(())
}
