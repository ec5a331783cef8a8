//! Where fixes go: stdout JSON lines for people, the binary protocol over UDP for the robot
//! controller. Several sinks run at once; each encodes into fixed stack buffers, so sending
//! does not allocate. Extension point: a serial or MAVLink sink implements [`Sink`].

pub mod jsonl;
pub mod protocol;
pub mod udp;

use crate::pipeline::{Fix, FixFrame};
use protocol::Message;

/// A consumer of fixes. `send` must not block the loop for long and must never fail it:
/// delivery problems are counted and logged (rate-limited) by the sink itself.
pub trait Sink: Send {
    fn send(&mut self, fix: &Fix);
    fn flush(&mut self) {}
    /// For logs.
    fn describe(&self) -> String;
}

/// The wire message for a fix (f32 fields, ids truncated to the slots and to u16).
pub fn message_of(fix: &Fix) -> Message {
    let mut m = Message {
        fix: false,
        seq: fix.seq as u32,
        t_capture_us: fix.t_capture_us,
        latency_us: fix.latency_us.min(u32::MAX as u64) as u32,
        ..Message::default()
    };
    if let Some(p) = &fix.pose {
        m.fix = true;
        m.flags = if p.frame == FixFrame::World {
            protocol::FLAG_WORLD
        } else {
            0
        } | if p.ambiguous {
            protocol::FLAG_AMBIGUOUS
        } else {
            0
        };
        for (slot, id) in m.ids.iter_mut().zip(p.ids.iter()) {
            *slot = (*id).min(u16::MAX as u32) as u16;
        }
        m.n_ids = p.ids.len().min(protocol::MAX_IDS) as u8;
        let t = p.robot.translation;
        m.position = [t.x as f32, t.y as f32, t.z as f32];
        let q = p.robot.quaternion();
        let s = if q.w < 0.0 { -1.0 } else { 1.0 };
        m.quaternion = [
            (s * q.w) as f32,
            (s * q.i) as f32,
            (s * q.j) as f32,
            (s * q.k) as f32,
        ];
        m.heading = p.heading as f32;
        m.distance = p.distance as f32;
        m.reproj_px = p.reproj_px as f32;
        m.ambiguity = p.ambiguity as f32;
    }
    m
}

/// Parse an output spec: `jsonl:-` (stdout), `udp:HOST:PORT`.
pub fn open(spec: &str) -> anyhow::Result<Box<dyn Sink>> {
    if spec == "jsonl:-" || spec == "jsonl" || spec == "-" {
        return Ok(Box::new(jsonl::JsonlSink::stdout()));
    }
    if let Some(addr) = spec.strip_prefix("udp:") {
        return Ok(Box::new(udp::UdpSink::open(addr)?));
    }
    anyhow::bail!(
        "output '{spec}': expected jsonl:- or udp:HOST:PORT (serial:, mavlink-udp:, mavlink-serial: are not implemented yet)"
    )
}

/// Check an output spec without opening it (config validation).
pub fn check_spec(spec: &str) -> Result<(), String> {
    if spec == "jsonl:-" || spec == "jsonl" || spec == "-" {
        return Ok(());
    }
    if let Some(addr) = spec.strip_prefix("udp:") {
        let (host, port) = addr
            .rsplit_once(':')
            .ok_or_else(|| format!("'{spec}': expected udp:HOST:PORT"))?;
        if host.is_empty() {
            return Err(format!("'{spec}': missing host"));
        }
        port.parse::<u16>()
            .map_err(|_| format!("'{spec}': bad port '{port}'"))?;
        return Ok(());
    }
    Err(format!(
        "'{spec}': expected jsonl:- or udp:HOST:PORT (serial:, mavlink-udp:, mavlink-serial: are not implemented yet)"
    ))
}
