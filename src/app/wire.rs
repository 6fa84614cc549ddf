//! What both programs do at the MAVLink edge: frame and send a message on a link, decode what
//! arrives, log every frame to the tlog with wall-clock UNIX µs stamps.
use crate::link::dialect::MavSeverity;
use crate::link::{decode, DecodeCounters, Framer, MavHeader, MavMessage, Tlog, UdpLink};
use std::path::Path;
use std::time::{SystemTime, UNIX_EPOCH};

pub fn unix_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_micros() as u64)
        .unwrap_or(0)
}

/// Which of a program's links a datagram came on or goes to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum LinkId {
    /// The vehicle link (the daemon's state in, actuators out; the SITL's controller link).
    Vehicle,
    /// The ground-station link.
    Gcs,
}

impl LinkId {
    pub fn name(self) -> &'static str {
        match self {
            LinkId::Vehicle => "vehicle",
            LinkId::Gcs => "gcs",
        }
    }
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
        self.frame(msg);
        if let Err(e) = link.send(&self.out).await {
            tracing::debug!("send on {}: {e}", link.endpoint());
        }
    }

    /// Frame `msg` and send it to one address on `link`.
    pub async fn send_to(&mut self, link: &UdpLink, to: std::net::SocketAddr, msg: &MavMessage) {
        self.frame(msg);
        if let Err(e) = link.send_to(&self.out, to).await {
            tracing::debug!("send to {to} on {}: {e}", link.endpoint());
        }
    }

    fn frame(&mut self, msg: &MavMessage) {
        self.framer.encode(msg, &mut self.out);
        if let Some(t) = self.tlog.as_mut() {
            if let Err(e) = t.record(unix_us(), &self.out) {
                tracing::warn!("tlog: {e}");
            }
        }
    }

    pub async fn status(&mut self, link: &UdpLink, severity: MavSeverity, text: &str) {
        tracing::info!("status: {text}");
        self.send(link, &crate::link::gcs::status_text(severity, text))
            .await;
    }

    pub async fn named_float(&mut self, link: &UdpLink, time_us: u64, name: &str, value: f64) {
        self.send(link, &crate::link::gcs::named_float(time_us, name, value))
            .await;
    }

    pub async fn named_int(&mut self, link: &UdpLink, time_us: u64, name: &str, value: u64) {
        self.send(link, &crate::link::gcs::named_int(time_us, name, value))
            .await;
    }

    /// Decode one datagram into `out` (cleared first; its capacity is reused), logging each good
    /// frame; what does not decode is counted in `counters`.
    pub fn receive(
        &mut self,
        _link: LinkId,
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
