//! `markerloc run --source synthetic` with the console (`[http] listen` in a config, port 0):
//! every endpoint against what the run prints, then abuse — garbage, a 1 MB header, 50
//! connections at once, a client that never reads — while the pipeline keeps its frame rate
//! and the server keeps answering.

#![cfg(feature = "console")]

mod console_util;

use console_util::{get, http, Run};
use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

#[test]
fn console_endpoints_match_the_run_and_survive_abuse() {
    let run = Run::start("console-http");
    let addr = run.addr.clone();

    // /status: the pipeline is running and the console counts it (the synthetic source
    // renders its frames first, slowly on a busy machine).
    let st = run.wait_running();
    assert!(st["frames"].as_u64().unwrap() > 10, "{st}");
    assert!(st["fps"].as_f64().unwrap() > 0.0, "{st}");
    assert!(st["latency_ms"]["p99"].as_f64().is_some(), "{st}");
    assert!(st["fix"]["seq"].as_u64().is_some(), "{st}");

    // /config: the synthetic camera, the built-in map and the run's tracking (on by default;
    // the console once showed the stages' description, which has tracking off).
    let (code, _, body) = get(&addr, "/config");
    assert_eq!(code, 200);
    let cfg: serde_json::Value = serde_json::from_slice(&body).unwrap();
    assert_eq!(cfg["camera"]["width"], 640);
    assert_eq!(cfg["tracking"]["enabled"], true, "{cfg}");
    assert!(
        cfg["localiser"]["markers"].as_array().unwrap().len() >= 4,
        "{cfg}"
    );

    // /snapshot.png: the full-resolution grey frame.
    let (code, _, body) = get(&addr, "/snapshot.png");
    assert_eq!(code, 200);
    let png = image::load_from_memory(&body).unwrap();
    assert_eq!((png.width(), png.height()), (640, 480));
    assert_eq!(png.color(), image::ColorType::L8);

    // /stream.mjpg: two JPEG parts of the annotated picture (band of 12 rows on top).
    let mut s = TcpStream::connect(&addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    s.write_all(b"GET /stream.mjpg HTTP/1.1\r\nHost: t\r\n\r\n")
        .unwrap();
    let mut buf = Vec::new();
    let mut seqs = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(10);
    while seqs.len() < 2 && Instant::now() < deadline {
        let mut chunk = [0u8; 65536];
        let n = s.read(&mut chunk).unwrap();
        assert!(n > 0, "stream closed");
        buf.extend_from_slice(&chunk[..n]);
        while let Some((jpeg, seq, rest)) = console_util::mjpeg_part(&buf) {
            let img = image::load_from_memory(&jpeg).unwrap();
            assert_eq!((img.width(), img.height()), (640, 492));
            seqs.push(seq);
            buf = rest;
        }
    }
    assert!(
        seqs.len() >= 2 && seqs[1] > seqs[0],
        "two newer parts: {seqs:?}"
    );
    drop(s);

    // /events: the fix of one event is the stdout line of that frame, byte for byte.
    let mut s = TcpStream::connect(&addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    s.write_all(b"GET /events HTTP/1.1\r\nHost: t\r\n\r\n")
        .unwrap();
    let mut text = String::new();
    let data = loop {
        let mut chunk = [0u8; 4096];
        let n = s.read(&mut chunk).unwrap();
        assert!(n > 0);
        text.push_str(std::str::from_utf8(&chunk[..n]).unwrap());
        if let Some(i) = text.find("\ndata: ") {
            if let Some(j) = text[i + 7..].find('\n') {
                break text[i + 7..i + 7 + j].to_string();
            }
        }
    };
    drop(s);
    assert!(text.starts_with("HTTP/1.1 200"), "{text}");
    let ev: serde_json::Value = serde_json::from_str(&data).unwrap();
    let seq = ev["seq"].as_u64().unwrap();
    let line = run.wait_line(seq);
    assert_eq!(data, line, "event and stdout line of frame {seq}");

    // Abuse. Baseline rate first (frames per second printed on stdout).
    let rate = |secs: f64| {
        let a = run.lines();
        std::thread::sleep(Duration::from_secs_f64(secs));
        (run.lines() - a) as f64 / secs
    };
    let base = rate(2.0);
    assert!(base > 10.0, "baseline {base} fps");

    // Garbage and an oversized head get an error response, not a hang or a crash.
    let (code, _) = http(&addr, b"\x00\x01garbage\xff\r\n\r\n");
    assert_eq!(code, Some(400));
    let mut huge = b"GET /status HTTP/1.1\r\nX-Big: ".to_vec();
    huge.extend(std::iter::repeat_n(b'a', 1 << 20));
    huge.extend_from_slice(b"\r\n\r\n");
    let (code, _) = http(&addr, &huge);
    assert!(code == Some(431) || code.is_none(), "{code:?}");

    // A client that asks for the stream and never reads: its writes time out on its own
    // thread while everyone else is served.
    let mut slow = TcpStream::connect(&addr).unwrap();
    slow.write_all(b"GET /stream.mjpg HTTP/1.1\r\n\r\n")
        .unwrap();
    let mut slow2 = TcpStream::connect(&addr).unwrap();
    slow2.write_all(b"GET /events HTTP/1.1\r\n\r\n").unwrap();

    // 50 connections that send nothing: 16 are held (until their head timeout), the rest
    // refused with 503 at once.
    let mut idle: Vec<TcpStream> = (0..50)
        .filter_map(|_| TcpStream::connect(&addr).ok())
        .collect();
    let mut refused = 0;
    for c in &mut idle {
        c.set_read_timeout(Some(Duration::from_millis(300)))
            .unwrap();
        let mut b = [0u8; 64];
        if let Ok(n) = c.read(&mut b) {
            if b[..n].starts_with(b"HTTP/1.1 503") {
                refused += 1;
            }
        }
    }
    assert!(refused >= 50 - 16, "{refused} of 50 refused");
    let during = rate(2.0);
    drop(idle);

    // The server answers again, the pipeline kept its rate, the slow clients cost nothing.
    std::thread::sleep(Duration::from_millis(300));
    let (code, _, body) = get(&addr, "/status");
    assert_eq!(code, 200);
    let st: serde_json::Value = serde_json::from_slice(&body).unwrap();
    assert!(
        st["console"]["rejected_busy"].as_u64().unwrap() >= 34,
        "{st}"
    );
    assert!(st["console"]["bad_requests"].as_u64().unwrap() >= 2, "{st}");
    let after = rate(2.0);
    eprintln!("frames/s: baseline {base:.1}, during abuse {during:.1}, after {after:.1}");
    assert!(
        during > 0.7 * base && after > 0.7 * base,
        "{base} {during} {after}"
    );
    let (code, _, body) = get(&addr, "/snapshot.png");
    assert_eq!(code, 200, "{}", String::from_utf8_lossy(&body));
    drop((slow, slow2));

    let summary = run.stop();
    assert!(summary["fix_rate"].as_f64().unwrap() > 0.9, "{summary}");
}

#[path = "pty_util/mod.rs"]
mod pty_util;

/// Read a pty master until `stop`, then close both ends (the adapter is pulled out). Returns
/// the frames read.
fn far_end(
    master: std::os::fd::OwnedFd,
    slave: std::os::fd::OwnedFd,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> std::thread::JoinHandle<usize> {
    std::thread::spawn(move || {
        let mut n = 0;
        while !stop.load(std::sync::atomic::Ordering::Relaxed) {
            n += pty_util::read_frames(&master, 1000, Duration::from_millis(50)).len();
        }
        drop((master, slave));
        n
    })
}

/// `/status` until `ok` holds for the serial device's entry (waits up to 20 s).
fn wait_device(
    addr: &str,
    what: &str,
    ok: impl Fn(&serde_json::Value) -> bool,
) -> serde_json::Value {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let (_, _, body) = get(addr, "/status");
        let st: serde_json::Value = serde_json::from_slice(&body).unwrap();
        let dev = st["faults"]
            .as_array()
            .and_then(|a| {
                a.iter()
                    .find(|d| d["device"].as_str().unwrap_or("").starts_with("serial "))
            })
            .cloned()
            .unwrap_or(serde_json::Value::Null);
        if ok(&dev) {
            return dev;
        }
        assert!(Instant::now() < deadline, "{what}: {}", st["faults"]);
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// The recording's file and size on `/status`, and the serial output's health: up with no
/// faults, then the "adapter" is pulled
/// out (the pty closes; writes fail), then a new one appears under the same name — the counts
/// the page shows are the sink's own (`SerialLink` faults and reopens).
#[test]
fn status_shows_a_serial_port_pulled_out_and_back() {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;
    let dir = std::env::temp_dir().join(format!("markerloc-console-pty-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let link = dir.join("ttyROBOT");
    let repoint = |target: &std::path::Path| {
        let _ = std::fs::remove_file(&link);
        std::os::unix::fs::symlink(target, &link).unwrap();
    };
    let (m1, s1, p1) = pty_util::pty();
    // openpty's fds are inherited by children: markerloc would hold the master open itself
    // and the port would never go away.
    for fd in [&m1, &s1] {
        // SAFETY: fcntl on an fd this test owns.
        unsafe {
            libc::fcntl(
                std::os::fd::AsRawFd::as_raw_fd(fd),
                libc::F_SETFD,
                libc::FD_CLOEXEC,
            )
        };
    }
    repoint(&p1);
    let stop1 = Arc::new(AtomicBool::new(false));
    let reader1 = far_end(m1, s1, Arc::clone(&stop1));
    let spec = format!("serial:{}:115200", link.display());
    let rec = dir.join("rec");
    let run = Run::start_with(
        "console-serial",
        "[output.serial]\nreopen_max_s = 0.3\n",
        &[
            "--output",
            "jsonl:-",
            "--output",
            &spec,
            "--record",
            rec.to_str().unwrap(),
        ],
    );
    run.wait_running();
    // Recording: the file being written and its size, as on disk.
    let deadline = Instant::now() + Duration::from_secs(20);
    let r = loop {
        let (_, _, body) = get(&run.addr, "/status");
        let st: serde_json::Value = serde_json::from_slice(&body).unwrap();
        let r = st["recording"].clone();
        if r["current_bytes"].as_u64().unwrap_or(0) > 0 {
            break r;
        }
        assert!(Instant::now() < deadline, "recording: {r}");
        std::thread::sleep(Duration::from_millis(200));
    };
    let current = r["current"].as_str().unwrap();
    assert!(current.ends_with(".mcap"), "{r}");
    assert_eq!(r["dir"], rec.display().to_string(), "{r}");
    let on_disk = std::fs::metadata(rec.join(current)).unwrap().len();
    assert!(
        on_disk >= r["current_bytes"].as_u64().unwrap(),
        "{r} vs {on_disk} on disk"
    );
    let name = format!("serial {}", link.display());
    let d = wait_device(&run.addr, "serial up", |d| d["up"] == true);
    assert_eq!(d["device"], name.as_str(), "{d}");
    assert_eq!(
        (d["faults"].as_u64(), d["reopens"].as_u64()),
        (Some(0), Some(0)),
        "{d}"
    );

    // Pulled out: both ends of the pty close.
    stop1.store(true, Ordering::Relaxed);
    assert!(reader1.join().unwrap() > 0, "the far end read frames");
    let d = wait_device(&run.addr, "fault counted", |d| {
        d["faults"].as_u64().unwrap_or(0) >= 1 && d["up"] == false
    });
    assert_eq!(d["reopens"], 0, "{d}");
    assert!(d["dropped"].as_u64().unwrap() >= 1, "{d}");

    // Plugged back in under the same name.
    let (m2, s2, p2) = pty_util::pty();
    repoint(&p2);
    let stop2 = Arc::new(AtomicBool::new(false));
    let reader2 = far_end(m2, s2, Arc::clone(&stop2));
    let d = wait_device(&run.addr, "reopened", |d| d["up"] == true);
    assert_eq!(d["reopens"], 1, "{d}");
    // And frames reach the new far end.
    std::thread::sleep(Duration::from_millis(500));
    let summary = run.stop();
    assert!(summary["frames"].as_u64().unwrap() > 0, "{summary}");
    stop2.store(true, Ordering::Relaxed);
    assert!(reader2.join().unwrap() > 5, "frames after the reopen");
    std::fs::remove_dir_all(&dir).ok();
}
