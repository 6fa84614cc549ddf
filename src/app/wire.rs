//! What both programs do at the MAVLink edge: frame and send a message on a link, decode what
//! arrives, log every frame to the tlog with wall-clock UNIX µs stamps.
use crate::link::dialect::{
    MavSeverity, NAMED_VALUE_FLOAT_DATA, NAMED_VALUE_INT_DATA, STATUSTEXT_DATA,
};
use crate::link::{decode, DecodeCounters, Framer, MavHeader, MavMessage, Tlog, UdpLink};
use std::path::Path;
use std::time::{SystemTime, UNIX_EPOCH};

pub fn unix_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_micros() as u64)
        .unwrap_or(0)
}

/// A program's MAVLink identity, its tlog and a reusable frame buffer.
pub struct Wire {
    framer: Framer,
    tlog: Option<Tlog>,
    out: Vec<u8>,
}

impl Wire {
    pub fn new(system_id: u8, component_id: u8, tlog: Option<&Path>) -> std::io::Result<Self> {
        Ok(Self {
            framer: Framer::new(system_id, component_id),
            tlog: tlog.map(Tlog::create).transpose()?,
            out: Vec::with_capacity(crate::link::codec::MAX_FRAME_LEN),
        })
    }

    /// Frame `msg` and send it on `link`; a send error is logged, never fatal.
    pub async fn send(&mut self, link: &UdpLink, msg: &MavMessage) {
        self.framer.encode(msg, &mut self.out);
        if let Some(t) = self.tlog.as_mut() {
            if let Err(e) = t.record(unix_us(), &self.out) {
                tracing::warn!("tlog: {e}");
            }
        }
        if let Err(e) = link.send(&self.out).await {
            tracing::debug!("send on {}: {e}", link.endpoint());
        }
    }

    pub async fn status(&mut self, link: &UdpLink, severity: MavSeverity, text: &str) {
        tracing::info!("status: {text}");
        let msg = MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity,
            text: truncate(text, 50).into(),
            id: 0,
            chunk_seq: 0,
        });
        self.send(link, &msg).await;
    }

    pub async fn named_float(&mut self, link: &UdpLink, time_us: u64, name: &str, value: f64) {
        let msg = MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
            time_boot_ms: crate::link::convert::boot_ms(time_us),
            value: value as f32,
            name: truncate(name, 10).into(),
        });
        self.send(link, &msg).await;
    }

    pub async fn named_int(&mut self, link: &UdpLink, time_us: u64, name: &str, value: u64) {
        let msg = MavMessage::NAMED_VALUE_INT(NAMED_VALUE_INT_DATA {
            time_boot_ms: crate::link::convert::boot_ms(time_us),
            value: value.min(i32::MAX as u64) as i32,
            name: truncate(name, 10).into(),
        });
        self.send(link, &msg).await;
    }

    /// Decode one datagram into `out` (cleared first; its capacity is reused), logging each good
    /// frame; what does not decode is counted in `counters`.
    pub fn receive(
        &mut self,
        datagram: &[u8],
        counters: &mut DecodeCounters,
        out: &mut Vec<(MavHeader, MavMessage)>,
    ) {
        out.clear();
        let now = unix_us();
        for f in decode(datagram, counters).flatten() {
            if let Some(t) = self.tlog.as_mut() {
                if let Err(e) = t.record(now, f.raw) {
                    tracing::warn!("tlog: {e}");
                }
            }
            out.push((f.header, f.msg));
        }
    }

    pub fn maybe_flush(&mut self) {
        if let Some(t) = self.tlog.as_mut() {
            if let Err(e) = t.maybe_flush(unix_us()) {
                tracing::warn!("tlog flush: {e}");
            }
        }
    }

    pub fn flush(&mut self) {
        if let Some(t) = self.tlog.as_mut() {
            if let Err(e) = t.flush() {
                tracing::warn!("tlog flush: {e}");
            }
        }
    }
}

fn truncate(s: &str, n: usize) -> &str {
    let mut end = s.len().min(n);
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    &s[..end]
}

/// Resolves on SIGINT or SIGTERM.
pub async fn shutdown_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = term.recv() => {}
                }
            }
            Err(_) => {
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}
