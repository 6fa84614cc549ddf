//! What both programs do at the MAVLink edge: frame (and sign) and send a message on a link,
//! decode what arrives and apply the signing policy, log every frame to the tlog with wall-clock
//! UNIX µs stamps.
//!
//! Signing policy, with a key: everything sent is signed; a received frame is accepted only if it
//! is correctly signed and not a replay, or unsigned on a link that `[signing]
//! allow_unsigned_links` names. Without a key nothing is signed or checked. SETUP_SIGNING is
//! refused either way: keys come only from the key file. One signing stream per program (link
//! id 0): its timestamps increase across all its links, and each peer hears it on one link.
use crate::link::dialect::MavSeverity;
use crate::link::signing::{
    strip_signature, timestamp_from_unix_us, Signer, Verdict, Verifier, SIGNATURE_LEN,
};
use crate::link::{
    decode, DecodeCounters, Framer, LinkName, MavHeader, MavMessage, SigningConfig,
    SigningCounters, SigningKey, Tlog, UdpLink,
};
use mavlink::Message;
use std::path::Path;
use std::time::{SystemTime, UNIX_EPOCH};

pub fn unix_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_micros() as u64)
        .unwrap_or(0)
}

/// The signature link id of everything this program sends.
const LINK_ID: u8 = 0;

struct Security {
    signer: Signer,
    verifier: Verifier,
    allow_unsigned: Vec<LinkName>,
}

/// A program's MAVLink identity, its signing state, its tlog and reusable frame buffers.
pub struct Wire {
    framer: Framer,
    tlog: Option<Tlog>,
    out: Vec<u8>,
    /// A frame as the tlog keeps it (signature stripped).
    logged: Vec<u8>,
    security: Option<Security>,
    signing: SigningCounters,
}

impl Wire {
    /// `signing`: the key and the policy; `None`, no signing.
    pub fn new(
        system_id: u8,
        component_id: u8,
        tlog: Option<&Path>,
        signing: Option<(SigningKey, &SigningConfig)>,
    ) -> std::io::Result<Self> {
        let security = signing.map(|(key, cfg)| Security {
            signer: Signer::new(key.clone()),
            verifier: Verifier::new(key, cfg.max_streams),
            allow_unsigned: cfg.allow_unsigned_links.clone(),
        });
        Ok(Self {
            framer: Framer::new(system_id, component_id),
            tlog: tlog.map(Tlog::create).transpose()?,
            out: Vec::with_capacity(crate::link::codec::MAX_FRAME_LEN),
            logged: Vec::with_capacity(crate::link::codec::MAX_FRAME_LEN),
            security,
            signing: SigningCounters::default(),
        })
    }

    /// What the signing policy has rejected so far.
    pub fn signing_counters(&self) -> SigningCounters {
        self.signing
    }

    pub fn signs(&self) -> bool {
        self.security.is_some()
    }

    /// Frame `msg` (signed, with a key) and send it on `link`; a send error is logged, never
    /// fatal.
    pub async fn send(&mut self, link: &UdpLink, msg: &MavMessage) {
        self.frame(msg);
        if let Err(e) = link.send(&self.out).await {
            tracing::debug!("send on {}: {e}", link.endpoint());
        }
    }

    /// Frame `msg` (signed, with a key) and send it to one address on `link`.
    pub async fn send_to(&mut self, link: &UdpLink, to: std::net::SocketAddr, msg: &MavMessage) {
        self.frame(msg);
        if let Err(e) = link.send_to(&self.out, to).await {
            tracing::debug!("send to {to} on {}: {e}", link.endpoint());
        }
    }

    /// Frames (and signs) `msg` into `self.out` and logs it.
    fn frame(&mut self, msg: &MavMessage) {
        let now = unix_us();
        match self.security.as_mut() {
            Some(s) => self.framer.encode_signed(
                msg,
                &mut self.out,
                &mut s.signer,
                LINK_ID,
                timestamp_from_unix_us(now),
            ),
            None => self.framer.encode(msg, &mut self.out),
        }
        if let Some(t) = self.tlog.as_mut() {
            strip_signature(
                &self.out,
                MavMessage::extra_crc(msg.message_id()),
                &mut self.logged,
            );
            if let Err(e) = t.record(now, &self.logged) {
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

    /// Decode one datagram that arrived on `link` into `out` (cleared first; its capacity is
    /// reused), keeping the frames the signing policy accepts and logging them; what does not
    /// decode is counted in `counters`, what the policy rejects in
    /// [`signing_counters`](Self::signing_counters).
    pub fn receive(
        &mut self,
        link: LinkName,
        datagram: &[u8],
        counters: &mut DecodeCounters,
        out: &mut Vec<(MavHeader, MavMessage)>,
    ) {
        out.clear();
        let now = unix_us();
        for f in decode(datagram, counters).flatten() {
            if !self.admit(link, f.raw, &f.header, &f.msg, now) {
                continue;
            }
            if let Some(t) = self.tlog.as_mut() {
                strip_signature(
                    f.raw,
                    MavMessage::extra_crc(f.msg.message_id()),
                    &mut self.logged,
                );
                if let Err(e) = t.record(now, &self.logged) {
                    tracing::warn!("tlog: {e}");
                }
            }
            out.push((f.header, f.msg));
        }
    }

    /// The signing policy for one decoded frame; counts and logs (rate-limited) what it refuses.
    fn admit(
        &mut self,
        link: LinkName,
        raw: &[u8],
        h: &MavHeader,
        msg: &MavMessage,
        now_us: u64,
    ) -> bool {
        let c = &mut self.signing;
        if matches!(msg, MavMessage::SETUP_SIGNING(_)) {
            c.sig_setup += 1;
            warn_some(c.sig_setup, || {
                format!(
                    "SETUP_SIGNING from {}/{} on the {} link refused: keys come only from the key file",
                    h.system_id,
                    h.component_id,
                    link.name()
                )
            });
            return false;
        }
        let Some(s) = self.security.as_mut() else {
            return true;
        };
        let verdict = s.verifier.verify(raw, timestamp_from_unix_us(now_us));
        c.sig_evict = s.verifier.evicted;
        let (n, why) = match verdict {
            Verdict::Valid => {
                c.sig_ok += 1;
                // The spec's rule: a newer timestamp from a signed peer moves our clock on.
                if raw.len() >= SIGNATURE_LEN {
                    let t = &raw[raw.len() - SIGNATURE_LEN + 1..raw.len() - 6];
                    let mut b = [0u8; 8];
                    b[..6].copy_from_slice(t);
                    s.signer.observe(u64::from_le_bytes(b));
                }
                return true;
            }
            Verdict::Unsigned if s.allow_unsigned.contains(&link) => return true,
            Verdict::Unsigned => {
                c.sig_unsig += 1;
                (c.sig_unsig, "unsigned")
            }
            Verdict::BadSignature => {
                c.sig_bad += 1;
                (c.sig_bad, "badly signed")
            }
            Verdict::Replay => {
                c.sig_replay += 1;
                (c.sig_replay, "replayed")
            }
        };
        warn_some(n, || {
            format!(
                "{why} frame (message {}) from {}/{} on the {} link dropped ({n} so far)",
                msg.message_id(),
                h.system_id,
                h.component_id,
                link.name()
            )
        });
        false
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

/// Logs the 1st-10th, then every 1000th occurrence of a cause.
fn warn_some(n: u64, text: impl FnOnce() -> String) {
    if n <= 10 || n.is_multiple_of(1000) {
        tracing::warn!("{}", text());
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::dialect::{HEARTBEAT_DATA, SETUP_SIGNING_DATA};

    fn key() -> SigningKey {
        SigningKey::new([0x42; 32])
    }

    fn now() -> u64 {
        timestamp_from_unix_us(unix_us())
    }

    fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA::default())
    }

    /// Frames from the ground station (255/190): signed with `key`, or not.
    struct Peer {
        framer: Framer,
        signer: Signer,
    }

    impl Peer {
        fn new(key: SigningKey) -> Self {
            Self {
                framer: Framer::new(255, 190),
                signer: Signer::new(key),
            }
        }
        fn signed(&mut self, msg: &MavMessage) -> Vec<u8> {
            let mut out = Vec::new();
            self.framer
                .encode_signed(msg, &mut out, &mut self.signer, 0, now());
            out
        }
        fn unsigned(&mut self, msg: &MavMessage) -> Vec<u8> {
            let mut out = Vec::new();
            self.framer.encode(msg, &mut out);
            out
        }
    }

    fn accepted(w: &mut Wire, link: LinkName, d: &[u8]) -> usize {
        let mut c = DecodeCounters::default();
        let mut out = Vec::new();
        w.receive(link, d, &mut c, &mut out);
        assert_eq!(c.frames_ok, 1, "the frame decodes");
        out.len()
    }

    #[test]
    fn with_a_key_only_fresh_correctly_signed_frames_pass() {
        let cfg = SigningConfig::default();
        let mut w = Wire::new(1, 191, None, Some((key(), &cfg))).unwrap();
        let mut gcs = Peer::new(key());
        let good = gcs.signed(&heartbeat());
        assert_eq!(accepted(&mut w, LinkName::Gcs, &good), 1);
        // Unsigned: refused on both links (no link allowed by default).
        let plain = gcs.unsigned(&heartbeat());
        assert_eq!(accepted(&mut w, LinkName::Gcs, &plain), 0);
        assert_eq!(accepted(&mut w, LinkName::Vehicle, &plain), 0);
        // Badly signed: last byte of the signature.
        let mut bad = gcs.signed(&heartbeat());
        let n = bad.len();
        bad[n - 1] ^= 0xff;
        assert_eq!(accepted(&mut w, LinkName::Gcs, &bad), 0);
        // Replayed.
        assert_eq!(accepted(&mut w, LinkName::Gcs, &good), 0);
        // Another key.
        let mut intruder = Peer::new(SigningKey::new([1; 32]));
        let forged = intruder.signed(&heartbeat());
        assert_eq!(accepted(&mut w, LinkName::Vehicle, &forged), 0);
        // SETUP_SIGNING, even correctly signed, is refused.
        let setup = gcs.signed(&MavMessage::SETUP_SIGNING(SETUP_SIGNING_DATA::default()));
        assert_eq!(accepted(&mut w, LinkName::Gcs, &setup), 0);
        // And a fresh signed frame still passes after all that.
        let next = gcs.signed(&heartbeat());
        assert_eq!(accepted(&mut w, LinkName::Gcs, &next), 1);
        let c = w.signing_counters();
        assert_eq!(
            (c.sig_ok, c.sig_unsig, c.sig_bad, c.sig_replay, c.sig_setup),
            (2, 2, 2, 1, 1),
            "{c:?}"
        );
        assert_eq!(c.rejected(), 6);
    }

    #[test]
    fn unsigned_frames_only_on_the_links_named() {
        let cfg = SigningConfig {
            allow_unsigned_links: vec![LinkName::Vehicle],
            ..Default::default()
        };
        let mut w = Wire::new(1, 191, None, Some((key(), &cfg))).unwrap();
        let mut peer = Peer::new(key());
        let plain = peer.unsigned(&heartbeat());
        assert_eq!(accepted(&mut w, LinkName::Vehicle, &plain), 1);
        assert_eq!(accepted(&mut w, LinkName::Gcs, &plain), 0);
        // A bad signature is still refused on the allowed link.
        let mut bad = peer.signed(&heartbeat());
        bad[12] ^= 1;
        let n = bad.len();
        // (Keep the CRC right, so it is the signature that fails.)
        let crc = mavlink::calculate_crc(&bad[1..n - 15], MavMessage::extra_crc(0));
        bad[n - 15..n - 13].copy_from_slice(&crc.to_le_bytes());
        assert_eq!(accepted(&mut w, LinkName::Vehicle, &bad), 0);
        let c = w.signing_counters();
        assert_eq!((c.sig_unsig, c.sig_bad), (1, 1), "{c:?}");
    }

    #[test]
    fn without_a_key_nothing_is_checked_but_setup_signing_is_refused() {
        let mut w = Wire::new(1, 191, None, None).unwrap();
        let mut peer = Peer::new(key());
        assert_eq!(
            accepted(&mut w, LinkName::Gcs, &peer.unsigned(&heartbeat())),
            1
        );
        assert_eq!(
            accepted(&mut w, LinkName::Gcs, &peer.signed(&heartbeat())),
            1
        );
        let setup = peer.unsigned(&MavMessage::SETUP_SIGNING(SETUP_SIGNING_DATA::default()));
        assert_eq!(accepted(&mut w, LinkName::Vehicle, &setup), 0);
        assert_eq!(w.signing_counters().sig_setup, 1);
        assert_eq!(w.signing_counters().rejected(), 1);
    }
}
