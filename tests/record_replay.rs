//! Recording and replay end to end, through the binary: `run --record` on the synthetic source,
//! `replay --compare` reproduces every message bit for bit; a tampered message is reported; a
//! truncated or corrupted log replays what is intact and says what was lost; `kill -9` during
//! recording loses at most the frames of the last chunk (plus the few queued for the disk).

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_markerloc"))
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("markerloc-rec-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A small synthetic scene (fast to render) and a recording section.
fn config(dir: &Path, extra: &str) -> PathBuf {
    config_unique(dir, 6, extra)
}

/// [`config`] with `unique` distinct views along the path (more = smaller steps, video-like).
fn config_unique(dir: &Path, unique: usize, extra: &str) -> PathBuf {
    let p = dir.join("markerloc.toml");
    std::fs::write(
        &p,
        format!(
            "[source.synthetic]\nwidth = 320\nheight = 240\nunique = {unique}\n[health]\nevery_s = 0\n{extra}"
        ),
    )
    .unwrap();
    p
}

fn mcaps(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    v.sort();
    v
}

/// Run `replay ARGS`; (exit code, summary JSON, stderr).
fn replay(args: &[&str]) -> (i32, serde_json::Value, String) {
    let out = bin()
        .arg("replay")
        .args(args)
        .arg("--no-progress")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    let last = stdout.lines().last().unwrap_or("{}");
    let v: serde_json::Value = serde_json::from_str(last).unwrap_or_else(|e| {
        panic!("summary line not JSON ({e}): {last}\nstderr: {stderr}");
    });
    (out.status.code().unwrap_or(-1), v, stderr)
}

/// Record `frames` frames at 100 fps (the synthetic source is live: unpaced, it would outrun
/// the pipeline and most frames would be dropped before processing); returns the record folder and the run's stdout lines.
fn record(name: &str, frames: u32, extra: &str) -> (PathBuf, Vec<String>) {
    record_views(name, frames, 6, extra)
}

fn record_views(name: &str, frames: u32, unique: usize, extra: &str) -> (PathBuf, Vec<String>) {
    let dir = tmp(name);
    let rec = dir.join("rec");
    let cfg = config_unique(&dir, unique, extra);
    let out = bin()
        .args(["run", "--config"])
        .arg(&cfg)
        .args(["--fps", "100", "--frames", &frames.to_string(), "--record"])
        .arg(&rec)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "run failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(String::from)
        .collect();
    (rec, lines)
}

#[test]
fn record_then_replay_compare_is_identical_and_tampering_is_caught() {
    let (rec, lines) = record("roundtrip", 300, "[record]\nmax_file_mb = 8\n");
    let summary: serde_json::Value = serde_json::from_str(lines.last().unwrap()).unwrap();
    // The source is live: on a busy machine the pipeline may skip a few frames (latest wins);
    // every processed frame must be recorded.
    let frames = summary["frames"].as_u64().unwrap();
    assert!(frames >= 200, "{summary}");
    assert_eq!(summary["record"]["frames"], frames, "{summary}");
    assert_eq!(summary["record"]["dropped"], 0, "{summary}");
    let files = mcaps(&rec);
    assert!(files.len() >= 2, "8 MiB rotation: {} files", files.len());

    let (code, v, stderr) = replay(&[rec.to_str().unwrap(), "--compare"]);
    assert_eq!(code, 0, "{v}\n{stderr}");
    assert_eq!(v["frames"], frames, "{v}");
    assert_eq!(v["identical"], frames, "{v}\n{stderr}");
    assert_eq!(v["different"], 0);
    assert_eq!(v["bytes_lost"], 0, "{stderr}");
    assert!(v["fixes"].as_u64().unwrap() * 10 > frames * 9, "{v}");

    // The detector's thread count does not change a bit.
    let (code, v, stderr) = replay(&[rec.to_str().unwrap(), "--compare", "--threads", "2"]);
    assert_eq!((code, &v["identical"]), (0, &v["frames"]), "{v}\n{stderr}");

    // Replay's JSON lines are the live run's, byte for byte.
    let out = bin()
        .args(["replay", "--no-progress"])
        .arg(&rec)
        .output()
        .unwrap();
    let replayed: Vec<String> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(String::from)
        .collect();
    let n = frames as usize;
    assert_eq!(replayed.len(), n + 1);
    assert_eq!(&replayed[..n], &lines[..n]);

    // The same log through `run --source log:` processes every recorded frame.
    let out = bin()
        .args(["run", "--length", "0.2", "--calibration"])
        .arg(write_synthetic_calibration(rec.parent().unwrap()))
        .arg("--source")
        .arg(format!("log:{}", rec.display()))
        .args(["--health-every", "0"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = String::from_utf8_lossy(&out.stdout);
    let sum: serde_json::Value = serde_json::from_str(s.lines().last().unwrap()).unwrap();
    assert_eq!(sum["frames"], frames, "{sum}");

    // One altered message in a copy of the first file: --compare must report exactly it.
    let tampered = rec.parent().unwrap().join("tampered.mcap");
    tamper_first_fix(&files[0], &tampered);
    let (code, v, stderr) = replay(&[tampered.to_str().unwrap(), "--compare"]);
    assert_eq!(code, 1, "{v}\n{stderr}");
    assert_eq!(v["different"], 1, "{v}");
    assert!(stderr.contains("JSON line differs"), "{stderr}");
}

/// The synthetic source's camera as an OpenCV YAML file (320x240, f = 0.85·width).
fn write_synthetic_calibration(dir: &Path) -> PathBuf {
    let p = dir.join("cam.yml");
    let f = 0.85 * 320.0;
    std::fs::write(
        &p,
        format!(
            "%YAML:1.0\n---\nimage_width: 320\nimage_height: 240\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ {f}, 0., 159.5, 0., {f}, 119.5, 0., 0., 1. ]\ndistortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n   data: [ 0., 0., 0., 0., 0. ]\n"
        ),
    )
    .unwrap();
    p
}

/// Copy `src` with the first `/markerloc/fix` message's latency changed (a different message).
fn tamper_first_fix(src: &Path, dst: &Path) {
    let buf = std::fs::read(src).unwrap();
    let out = std::fs::File::create(dst).unwrap();
    let mut w = mcap::WriteOptions::new()
        .compression(None)
        .create(std::io::BufWriter::new(out))
        .unwrap();
    let mut done = false;
    for m in mcap::MessageStream::new(&buf).unwrap() {
        let mut m = m.unwrap();
        if !done && m.channel.topic == "/markerloc/fix" {
            let s = String::from_utf8(m.data.to_vec()).unwrap();
            let s = s.replacen("\"fix\":", "\"fix\": ", 1);
            m.data = s.into_bytes().into();
            done = true;
        }
        w.write(&m).unwrap();
    }
    w.finish().unwrap();
    assert!(done);
}

#[test]
fn truncated_and_corrupt_logs_replay_what_is_intact() {
    let (rec, _) = record("damage", 60, "[record]\nchunk_kb = 128\n");
    let file = &mcaps(&rec)[0];
    let buf = std::fs::read(file).unwrap();
    let dir = rec.parent().unwrap();
    let (code, v0, stderr) = replay(&[file.to_str().unwrap(), "--compare"]);
    assert_eq!(code, 0, "{v0}\n{stderr}");

    // Cut at 60 %: the tail chunk and the summary are gone.
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &buf[..buf.len() * 6 / 10]).unwrap();
    let (code, v, stderr) = replay(&[cut.to_str().unwrap(), "--compare"]);
    assert_eq!(code, 0, "{v}\n{stderr}");
    let n = v["frames"].as_u64().unwrap();
    let total = v0["frames"].as_u64().unwrap();
    assert!(n >= total / 3 && n < total, "{v}");
    assert_eq!(v["identical"], n, "{stderr}");
    assert!(v["bytes_lost"].as_u64().unwrap() > 0, "{v}");
    assert!(stderr.contains("bytes are lost"), "{stderr}");

    // A flipped byte inside a chunk in the middle: that chunk is skipped, later ones replay.
    let bad = dir.join("bad.mcap");
    let mut b = buf.clone();
    let mid = b.len() / 2;
    b[mid] ^= 0x5a;
    std::fs::write(&bad, &b).unwrap();
    let (code, v, stderr) = replay(&[bad.to_str().unwrap(), "--compare"]);
    assert_eq!(code, 0, "{v}\n{stderr}");
    assert_eq!(v["chunks_lost"], 1, "{v}\n{stderr}");
    let n = v["frames"].as_u64().unwrap();
    assert!(
        n + 4 >= total && n < total,
        "one chunk (about 2 frames) lost of {total}: {v}"
    );
    // After the gap the replay's tracker searches whole frames until the live run did too
    // (docs/RECORDING.md): those frames are not compared, at most `full_search_ms` (200 ms, 20
    // frames at the 100 fps recorded here) of them; every other frame is identical.
    let not_in_step = v["not_in_step"].as_u64().unwrap();
    assert_eq!(v["different"], 0, "{v}\n{stderr}");
    assert!(not_in_step <= 20, "{v}");
    assert_eq!(
        v["identical"].as_u64().unwrap() + not_in_step,
        n,
        "{v}\n{stderr}"
    );
    assert!(stderr.contains("corrupt"), "{stderr}");

    // Not a log at all.
    let junk = dir.join("junk.mcap");
    std::fs::write(&junk, b"hello").unwrap();
    let out = bin()
        .args(["replay", "--no-progress"])
        .arg(&junk)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("not an MCAP file"));
}

#[test]
fn kill_9_during_recording_loses_at_most_the_last_chunk() {
    let dir = tmp("kill9");
    let rec = dir.join("rec");
    // 320x240 raw frames are ~100 kB of base64: a 256 KiB chunk holds about 3 frames.
    let cfg = config(
        &dir,
        "[record]\nchunk_kb = 256\nchunk_seconds = 0.25\nslots = 4\n",
    );
    let mut child = bin()
        .args(["run", "--config"])
        .arg(&cfg)
        .args(["--fps", "30", "--frames", "100000", "--record"])
        .arg(&rec)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for l in BufReader::new(stdout).lines() {
            if tx.send(l.unwrap()).is_err() {
                break;
            }
        }
    });
    // Let it record a few seconds' worth, then SIGKILL (no chance to flush anything).
    let mut printed = 0u64;
    let start = Instant::now();
    while printed < 90 && start.elapsed() < Duration::from_secs(120) {
        if rx.recv_timeout(Duration::from_millis(50)).is_ok() {
            printed += 1;
        }
    }
    child.kill().unwrap();
    child.wait().unwrap();
    while rx.try_recv().is_ok() {
        printed += 1;
    }
    assert!(printed >= 90, "the run printed only {printed} fixes");

    let (code, v, stderr) = replay(&[rec.to_str().unwrap(), "--compare"]);
    assert_eq!(code, 0, "{v}\n{stderr}");
    let got = v["frames"].as_u64().unwrap();
    assert_eq!(v["identical"], got, "{stderr}");
    assert!(
        stderr.contains("without a footer") || stderr.contains("lost"),
        "{stderr}"
    );
    // Lost: the chunk being filled (≤ 3 frames), the frames queued for the writer (≤ 4 slots)
    // and the one being written — at most 8 of the frames the run had answered.
    assert!(
        got + 8 >= printed && got <= printed,
        "printed {printed} fixes, recovered {got} frames"
    );
}

/// `run --record DIR` on the synthetic source with `cfg`; panics with stderr on failure.
fn record_into(cfg: &Path, rec: &Path, frames: u32) -> serde_json::Value {
    let out = bin()
        .args(["run", "--config"])
        .arg(cfg)
        .args(["--fps", "100", "--frames", &frames.to_string(), "--record"])
        .arg(rec)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "run failed: {stderr}");
    let stdout = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(stdout.lines().last().unwrap()).unwrap()
}

/// Two runs with different cameras (320x240 and 400x300 synthetic, so different intrinsics)
/// into one folder: nothing is overwritten (two runs in the same second share a file stem),
/// and each file replays bit for bit with its own setup — with the first run's camera the
/// second run's poses would differ.
#[test]
fn a_folder_of_two_runs_replays_each_with_its_own_setup() {
    let dir = tmp("tworuns");
    let rec = dir.join("rec");
    let mut frames = 0;
    for (w, h) in [(320, 240), (400, 300)] {
        let cfg = dir.join(format!("c{w}.toml"));
        std::fs::write(
            &cfg,
            format!("[source.synthetic]\nwidth = {w}\nheight = {h}\nunique = 6\n[health]\nevery_s = 0\n"),
        )
        .unwrap();
        let s = record_into(&cfg, &rec, 30);
        frames += s["record"]["frames"].as_u64().unwrap();
    }
    assert_eq!(mcaps(&rec).len(), 2, "{:?}", mcaps(&rec));
    let (code, v, stderr) = replay(&[rec.to_str().unwrap(), "--compare"]);
    assert_eq!(code, 0, "{v}\n{stderr}");
    assert_eq!(v["frames"], frames, "{v}");
    assert_eq!(v["identical"], frames, "{v}\n{stderr}");
    assert_eq!(v["setups"], 2, "{v}");
    assert!(stderr.contains("its own setup"), "{stderr}");
}

/// Files are created exclusively and never through a symlink: symlinks planted under every
/// name the run could pick in the next seconds point at a victim file, which must stay
/// untouched while the recording goes to the next free name and replays.
#[test]
fn recording_never_overwrites_or_follows_a_symlink() {
    let dir = tmp("symlink");
    let rec = dir.join("rec");
    std::fs::create_dir_all(&rec).unwrap();
    let victim = dir.join("victim.txt");
    std::fs::write(&victim, b"precious").unwrap();
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs();
    for t in now..now + 30 {
        let name = rec.join(format!("markerloc-{t}-0001.mcap"));
        std::os::unix::fs::symlink(&victim, name).unwrap();
    }
    let cfg = config(&dir, "");
    let s = record_into(&cfg, &rec, 20);
    assert_eq!(std::fs::read(&victim).unwrap(), b"precious");
    let files: Vec<String> = s["record"]["files"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f.as_str().unwrap().to_string())
        .collect();
    assert_eq!(files.len(), 1, "{s}");
    assert!(files[0].ends_with("-0002.mcap"), "{files:?}");
    let (code, v, stderr) = replay(&[&files[0], "--compare"]);
    assert_eq!(code, 0, "{v}\n{stderr}");
    assert_eq!(v["identical"], s["record"]["frames"], "{v}");
}

/// A recording made by markerloc at commit 0ab8e14 (before the issue-15 refactor and the
/// detector parameters added since: `run --frames 2 --record` with `frames = "png"`) still
/// replays bit for bit: the setup of an older log rebuilds the same pipeline.
#[test]
fn a_recording_made_before_the_refactor_replays_bit_for_bit() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/recording_0ab8e14");
    let (code, summary, stderr) = replay(&[dir.to_str().unwrap(), "--compare"]);
    assert_eq!(code, 0, "{stderr}");
    assert_eq!(summary["compared"], 2, "{summary}");
    assert_eq!(summary["identical"], 2, "{summary}");
    assert_eq!(summary["fixes"], 2, "{summary}");
}

/// Tracking on (the default): the setup says so, most frames are searched only around the
/// last markers, and the replay is identical frame for frame. A file of a rotated set replayed
/// alone starts mid-run, without the tracker's state: frames until the live run's next full
/// search are not compared (`not_in_step`, at most `full_search_ms` of capture time), every
/// later one is identical.
#[test]
fn a_recording_made_with_tracking_replays_identical_also_from_a_later_file() {
    use markerloc::record::reader::LogReader;
    let (rec, lines) = record_views("tracking", 300, 40, "[record]\nmax_file_mb = 8\n");
    let summary: serde_json::Value = serde_json::from_str(lines.last().unwrap()).unwrap();
    let frames = summary["frames"].as_u64().unwrap();
    let mut reader = LogReader::open(&rec).unwrap();
    let setup = reader.setup.clone().unwrap();
    assert!(setup.tracking.enabled, "{:?}", setup.tracking);
    let (mut tracked, mut n) = (0, 0);
    let mut times = vec![];
    while let Some(f) = reader.next_frame() {
        n += 1;
        let full = f.full_search_us.unwrap();
        assert!(full <= f.t_capture_us && f.t_capture_us - full < 200_000);
        tracked += usize::from(full != f.t_capture_us);
        times.push((f.file, f.t_capture_us, full));
    }
    assert_eq!(n, frames);
    assert!(tracked * 2 > n as usize, "{tracked} of {n} frames tracked");

    let (code, v, stderr) = replay(&[rec.to_str().unwrap(), "--compare"]);
    assert_eq!(code, 0, "{v}\n{stderr}");
    assert_eq!(
        (&v["identical"], &v["not_in_step"]),
        (&frames.into(), &0.into()),
        "{v}"
    );

    let files = mcaps(&rec);
    assert!(files.len() >= 2);
    let (code, v, stderr) = replay(&[files[1].to_str().unwrap(), "--compare"]);
    assert_eq!(code, 0, "{v}\n{stderr}");
    let in_file: Vec<_> = times.iter().filter(|t| t.0 == 1).collect();
    let skipped = in_file.iter().take_while(|t| t.1 != t.2).count() as u64;
    assert_eq!(v["not_in_step"], skipped, "{v}");
    assert_eq!(
        v["identical"].as_u64().unwrap() + skipped,
        in_file.len() as u64,
        "{v}"
    );
    assert_eq!(v["different"], 0, "{v}");

    // `--tracking off`: every frame a full search, also identical.
    let dir = tmp("tracking-off");
    let cfg = config(&dir, "");
    let rec_off = dir.join("rec");
    let out = bin()
        .args(["run", "--tracking", "off", "--config"])
        .arg(&cfg)
        .args(["--fps", "100", "--frames", "40", "--record"])
        .arg(&rec_off)
        .output()
        .unwrap();
    assert!(out.status.success());
    let mut reader = LogReader::open(&rec_off).unwrap();
    assert!(!reader.setup.clone().unwrap().tracking.enabled);
    while let Some(f) = reader.next_frame() {
        assert_eq!(f.full_search_us, Some(f.t_capture_us));
    }
    let (code, v, _) = replay(&[rec_off.to_str().unwrap(), "--compare"]);
    assert_eq!((code, &v["identical"]), (0, &v["frames"]), "{v}");
}

/// Frames that cannot reproduce the live run: downscaled or not stored are refused (exit 2,
/// naming the file and the way to process them anyway); JPEG frames replay with a warning, and
/// `--compare` then says how many frames differ instead of failing silently.
#[test]
fn replay_refuses_downscaled_frames_and_warns_on_lossy_ones() {
    for (name, extra) in [
        ("downscaled", "[record]\ndownscale = 2\n"),
        ("nopixels", "[record]\nframes = \"none\"\n"),
    ] {
        let (rec, _) = record(name, 5, extra);
        let out = bin()
            .args(["replay", "--no-progress", "--compare"])
            .arg(&rec)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{name}: {stderr}");
        assert!(stderr.contains("replay needs full-size frames"), "{stderr}");
        assert!(stderr.contains("run --source log:"), "{stderr}");
        assert!(stderr.contains(".mcap"), "names the file: {stderr}");
    }
    let (rec, _) = record("jpeg", 5, "[record]\nframes = \"jpeg:50\"\n");
    let (code, v, stderr) = replay(&[rec.to_str().unwrap(), "--compare"]);
    assert!(stderr.contains("(lossy); results will differ"), "{stderr}");
    assert_eq!(v["compared"], v["frames"], "{v}");
    let different = v["different"].as_u64().unwrap();
    assert_eq!(code, if different > 0 { 1 } else { 0 }, "{v}");
}
