//! MAVLink 2 message signing (mavlink.io, "Message Signing"): the secret key, a signer and a
//! verifier with the replay rule. Pure: no clocks, no I/O beyond reading the key file; the caller
//! passes the signing clock in ([`timestamp_from_unix_us`]).
//!
//! The SHA-256/48 itself is the `mavlink` crate's ([`MAVLinkV2MessageRaw::calculate_signature`]).
//! Its own `SigningData::verify_signature` is not used: it reads the system clock and answers one
//! `bool`, so a replay cannot be told from a forgery, and its stream table grows without bound.
use mavlink::MAVLinkV2MessageRaw;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Bytes after the CRC of a signed frame: link id, 48-bit timestamp, 48-bit signature.
pub const SIGNATURE_LEN: usize = 13;
/// The signing epoch, 2015-01-01 00:00:00 UTC, in UNIX seconds.
pub const SIGNING_EPOCH_UNIX_S: u64 = 1_420_070_400;
/// A new stream may start at most this far behind the newest timestamp seen (one minute, in the
/// timestamp's 10 µs units).
pub const NEW_STREAM_WINDOW: u64 = 6_000_000;
const TIMESTAMP_MASK: u64 = (1 << 48) - 1;
/// Largest file `SigningKey::load` reads (64 hex digits and whitespace fit many times over).
const KEY_FILE_MAX: u64 = 4096;

/// Signature timestamp (10 µs units since 2015-01-01) of a UNIX time in µs; 0 before 2015.
pub fn timestamp_from_unix_us(unix_us: u64) -> u64 {
    (unix_us.saturating_sub(SIGNING_EPOCH_UNIX_S * 1_000_000) / 10) & TIMESTAMP_MASK
}

/// The 32-byte shared secret. `Debug` does not print it.
#[derive(Clone, PartialEq, Eq)]
pub struct SigningKey([u8; 32]);

impl std::fmt::Debug for SigningKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("SigningKey(..)")
    }
}

#[derive(Debug, thiserror::Error)]
pub enum KeyError {
    #[error("signing key {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("signing key {path}: not a regular file")]
    NotAFile { path: String },
    #[error("signing key {path}: larger than {KEY_FILE_MAX} bytes, not a key file")]
    TooLarge { path: String },
    #[error("signing key {path}: {message}")]
    Format { path: String, message: String },
}

impl SigningKey {
    pub fn new(bytes: [u8; 32]) -> Self {
        Self(bytes)
    }

    pub fn bytes(&self) -> &[u8; 32] {
        &self.0
    }

    /// 64 hex digits (either case), whitespace around them allowed.
    pub fn from_hex(text: &str) -> Result<Self, String> {
        let t = text.trim();
        let n = t.chars().count();
        if n != 64 || !t.is_ascii() {
            return Err(format!(
                "expected 64 hex digits (32 bytes), got {n} characters"
            ));
        }
        let digit = |i: usize| {
            char::from(t.as_bytes()[i])
                .to_digit(16)
                .map(|d| d as u8)
                .ok_or_else(|| format!("character {} is not a hex digit", i + 1))
        };
        let mut key = [0u8; 32];
        for (i, b) in key.iter_mut().enumerate() {
            *b = digit(2 * i)? << 4 | digit(2 * i + 1)?;
        }
        Ok(Self(key))
    }

    /// Reads a key file (see [`from_hex`](Self::from_hex)); refuses anything but a small regular
    /// file, so `/dev/urandom` or a FIFO cannot hang the program.
    pub fn load(path: &Path) -> Result<Self, KeyError> {
        let p = || path.display().to_string();
        let io = |source| KeyError::Io { path: p(), source };
        let meta = std::fs::metadata(path).map_err(io)?;
        if !meta.is_file() {
            return Err(KeyError::NotAFile { path: p() });
        }
        if meta.len() > KEY_FILE_MAX {
            return Err(KeyError::TooLarge { path: p() });
        }
        let text = std::fs::read_to_string(path).map_err(io)?;
        Self::from_hex(&text).map_err(|message| KeyError::Format { path: p(), message })
    }
}

/// The named links of a program, as `[signing] allow_unsigned_links` names them. The SITL's
/// link to its controller is its `vehicle` link.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LinkName {
    Vehicle,
    Gcs,
}

impl LinkName {
    pub fn name(self) -> &'static str {
        match self {
            LinkName::Vehicle => "vehicle",
            LinkName::Gcs => "gcs",
        }
    }
}

/// `[signing]` in the daemon configuration and the SITL scenario. Used only with a key.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SigningConfig {
    /// Links on which unsigned frames are still accepted (e.g. a wired vehicle bus). Never any
    /// by default.
    #[serde(default)]
    pub allow_unsigned_links: Vec<LinkName>,
    /// Capacity of the replay table, streams (system, component, link id); the least recently
    /// seen is evicted (and counted) when it is full.
    #[serde(default = "default_max_streams")]
    pub max_streams: usize,
}

fn default_max_streams() -> usize {
    64
}

impl Default for SigningConfig {
    fn default() -> Self {
        Self {
            allow_unsigned_links: Vec::new(),
            max_streams: default_max_streams(),
        }
    }
}

impl crate::config::Validate for SigningConfig {
    fn validate(&self) -> Result<(), crate::config::KeyError> {
        if !(1..=4096).contains(&self.max_streams) {
            return Err(crate::config::KeyError::new(
                "max_streams",
                format!("must be 1..=4096, got {}", self.max_streams),
            ));
        }
        Ok(())
    }
}

/// Signs outgoing MAVLink 2 frames: one timestamp for all links, so it increases on each.
#[derive(Debug, Clone)]
pub struct Signer {
    key: SigningKey,
    last: u64,
}

impl Signer {
    pub fn new(key: SigningKey) -> Self {
        Self { key, last: 0 }
    }

    /// The timestamp for the next frame: `max(now, last + 1)`.
    pub fn next_timestamp(&mut self, now: u64) -> u64 {
        self.last = now.max(self.last + 1) & TIMESTAMP_MASK;
        self.last
    }

    /// Raises the clock to a timestamp seen on a correctly signed incoming frame (the spec's
    /// rule, so a node with a late clock does not start behind its peers).
    pub fn observe(&mut self, ts: u64) {
        self.last = self.last.max(ts);
    }

    /// Fills in the 13-byte trailer of `frame`: a complete signed MAVLink 2 frame whose
    /// incompatibility flags have `IFLAG_SIGNED` and whose CRC is already written.
    pub fn sign(&mut self, frame: &mut [u8], link_id: u8, now: u64) {
        let ts = self.next_timestamp(now);
        let n = frame.len();
        if !(SIGNATURE_LEN..=mavlink::consts::MAX_FRAME_SIZE).contains(&n) {
            return;
        }
        let trailer = n - SIGNATURE_LEN;
        frame[trailer] = link_id;
        frame[trailer + 1..trailer + 7].copy_from_slice(&ts.to_le_bytes()[..6]);
        let sig = signature(&self.key, frame);
        frame[trailer + 7..].copy_from_slice(&sig);
    }
}

/// SHA-256/48 of a signed frame (its own signature field is ignored), by the crate.
fn signature(key: &SigningKey, frame: &[u8]) -> [u8; 6] {
    let mut raw = MAVLinkV2MessageRaw::new();
    let n = frame.len().min(mavlink::consts::MAX_FRAME_SIZE);
    raw.as_mut_slice()[..n].copy_from_slice(&frame[..n]);
    let mut sig = [0u8; 6];
    raw.calculate_signature(key.bytes(), &mut sig);
    sig
}

/// What the verifier says about one decoded frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Correctly signed and newer than anything seen on its stream.
    Valid,
    /// No signature (MAVLink 1, or MAVLink 2 without `IFLAG_SIGNED`).
    Unsigned,
    /// The signature does not match the key.
    BadSignature,
    /// Correctly signed, but not newer than its stream's last frame, or a new stream more than a
    /// minute older than the newest timestamp seen.
    Replay,
}

#[derive(Debug, Clone, Copy)]
struct Stream {
    system: u8,
    component: u8,
    link: u8,
    timestamp: u64,
    /// Order of last use, for eviction.
    used: u64,
}

/// Checks signatures and the replay rule per (system, component, link id), in a table of fixed
/// capacity.
#[derive(Debug, Clone)]
pub struct Verifier {
    key: SigningKey,
    streams: Vec<Stream>,
    capacity: usize,
    /// Newest timestamp known: the local clock and every valid frame.
    newest: u64,
    uses: u64,
    /// Streams dropped from a full table.
    pub evicted: u64,
}

impl Verifier {
    pub fn new(key: SigningKey, capacity: usize) -> Self {
        let capacity = capacity.max(1);
        Self {
            key,
            streams: Vec::with_capacity(capacity),
            capacity,
            newest: 0,
            uses: 0,
            evicted: 0,
        }
    }

    pub fn streams(&self) -> usize {
        self.streams.len()
    }

    /// Judges one frame as decoded (`raw`: from its start marker to its end). `now` is the local
    /// signing clock ([`timestamp_from_unix_us`]); only a valid frame changes the table.
    pub fn verify(&mut self, raw: &[u8], now: u64) -> Verdict {
        self.newest = self.newest.max(now);
        let signed = raw.len() >= 10 + 2 + SIGNATURE_LEN
            && raw[0] == mavlink::MAV_STX_V2
            && raw[2] & mavlink::consts::v2::IFLAG_SIGNED != 0;
        if !signed {
            return Verdict::Unsigned;
        }
        let trailer = raw.len() - SIGNATURE_LEN;
        if signature(&self.key, raw) != raw[trailer + 7..] {
            return Verdict::BadSignature;
        }
        let link = raw[trailer];
        let mut ts = [0u8; 8];
        ts[..6].copy_from_slice(&raw[trailer + 1..trailer + 7]);
        let ts = u64::from_le_bytes(ts);
        let (system, component) = (raw[5], raw[6]);
        self.uses += 1;
        let used = self.uses;
        if let Some(s) = self
            .streams
            .iter_mut()
            .find(|s| (s.system, s.component, s.link) == (system, component, link))
        {
            if ts <= s.timestamp {
                return Verdict::Replay;
            }
            s.timestamp = ts;
            s.used = used;
        } else {
            if ts + NEW_STREAM_WINDOW < self.newest {
                return Verdict::Replay;
            }
            let s = Stream {
                system,
                component,
                link,
                timestamp: ts,
                used,
            };
            if self.streams.len() < self.capacity {
                self.streams.push(s);
            } else if let Some(old) = self.streams.iter_mut().min_by_key(|s| s.used) {
                *old = s;
                self.evicted += 1;
            }
        }
        self.newest = self.newest.max(ts);
        Verdict::Valid
    }
}

/// Rejections by the signing policy, one counter per cause (NAMED_VALUE_INT names).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SigningCounters {
    /// Correctly signed frames accepted.
    pub sig_ok: u64,
    pub sig_bad: u64,
    /// Unsigned frames rejected (not counted where a link allows them).
    pub sig_unsig: u64,
    pub sig_replay: u64,
    /// SETUP_SIGNING received and refused (keys come only from the file).
    pub sig_setup: u64,
    /// Streams evicted from the full replay table.
    pub sig_evict: u64,
}

impl SigningCounters {
    /// (name, value) for the 1 Hz NAMED_VALUE_INT report.
    pub fn named(&self) -> [(&'static str, u64); 5] {
        [
            ("sig_bad", self.sig_bad),
            ("sig_unsig", self.sig_unsig),
            ("sig_replay", self.sig_replay),
            ("sig_setup", self.sig_setup),
            ("sig_evict", self.sig_evict),
        ]
    }

    pub fn rejected(&self) -> u64 {
        self.sig_bad + self.sig_unsig + self.sig_replay + self.sig_setup
    }
}

/// A signed frame as a tlog should keep it (the spec's advice: no signatures in logs): the
/// trailer removed, the flag cleared, the CRC recomputed. Other frames are copied unchanged.
pub fn strip_signature(raw: &[u8], extra_crc: u8, out: &mut Vec<u8>) {
    out.clear();
    let signed = raw.len() >= 12 + SIGNATURE_LEN
        && raw[0] == mavlink::MAV_STX_V2
        && raw[2] & mavlink::consts::v2::IFLAG_SIGNED != 0;
    if !signed {
        out.extend_from_slice(raw);
        return;
    }
    let end = raw.len() - SIGNATURE_LEN - 2;
    out.extend_from_slice(&raw[..end]);
    out[2] &= !mavlink::consts::v2::IFLAG_SIGNED;
    let crc = mavlink::calculate_crc(&out[1..end], extra_crc);
    out.extend_from_slice(&crc.to_le_bytes());
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::codec::{decode, DecodeCounters, Framer};
    use crate::link::dialect::HEARTBEAT_DATA;
    use crate::link::MavMessage;
    use mavlink::Message;

    fn key() -> SigningKey {
        SigningKey::from_hex(&"0123456789abcdef".repeat(4)).unwrap()
    }

    fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA::default())
    }

    /// 2026-01-01 in signing units, a plausible "now".
    const NOW: u64 = (1_767_225_600 - SIGNING_EPOCH_UNIX_S) * 100_000;

    fn signed(f: &mut Framer, s: &mut Signer, link: u8, now: u64) -> Vec<u8> {
        let mut out = Vec::new();
        f.encode_signed(&heartbeat(), &mut out, s, link, now);
        out
    }

    #[test]
    fn key_parsing() {
        let k = key();
        assert_eq!(k.bytes()[0], 0x01);
        assert_eq!(k.bytes()[31], 0xef);
        let upper = format!("  \n{}\n\n", "0123456789ABCDEF".repeat(4));
        assert_eq!(SigningKey::from_hex(&upper).unwrap(), k);
        let e = SigningKey::from_hex("abcd").unwrap_err();
        assert!(e.contains("got 4 characters"), "{e}");
        let mut bad = "0".repeat(64);
        bad.replace_range(9..10, "g");
        let e = SigningKey::from_hex(&bad).unwrap_err();
        assert!(e.contains("character 10 is not"), "{e}");
        let e = SigningKey::from_hex(&"é".repeat(64)).unwrap_err();
        assert!(e.contains("64 hex digits"), "{e}");
        assert_eq!(format!("{k:?}"), "SigningKey(..)");
    }

    #[test]
    fn key_file_checks() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("key");
        std::fs::write(&p, format!("{}\n", "ab".repeat(32))).unwrap();
        assert_eq!(SigningKey::load(&p).unwrap().bytes(), &[0xab; 32]);
        let e = SigningKey::load(dir.path()).unwrap_err().to_string();
        assert!(e.contains("not a regular file"), "{e}");
        std::fs::write(&p, "x".repeat(5000)).unwrap();
        let e = SigningKey::load(&p).unwrap_err().to_string();
        assert!(e.contains("larger than"), "{e}");
        std::fs::write(&p, "abc").unwrap();
        let e = SigningKey::load(&p).unwrap_err().to_string();
        assert!(e.contains("key") && e.contains("64 hex digits"), "{e}");
        let e = SigningKey::load(&dir.path().join("missing"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing"), "{e}");
    }

    #[test]
    fn timestamps() {
        assert_eq!(timestamp_from_unix_us(0), 0);
        assert_eq!(
            timestamp_from_unix_us((SIGNING_EPOCH_UNIX_S + 1) * 1_000_000),
            100_000
        );
        let mut s = Signer::new(key());
        assert_eq!(s.next_timestamp(100), 100);
        // The clock stands still or goes back: still strictly increasing.
        assert_eq!(s.next_timestamp(100), 101);
        assert_eq!(s.next_timestamp(50), 102);
        s.observe(1000);
        assert_eq!(s.next_timestamp(500), 1001);
    }

    #[test]
    fn sign_verify_round_trip() {
        let mut f = Framer::new(1, 191);
        let mut s = Signer::new(key());
        let mut v = Verifier::new(key(), 8);
        for i in 0..5 {
            let d = signed(&mut f, &mut s, 2, NOW + i);
            // Still a valid frame for the decoder: CRC over the signed flag.
            let mut c = DecodeCounters::default();
            let fr = decode(&d, &mut c).next().unwrap().unwrap();
            assert!(fr.signed);
            assert_eq!(fr.msg, heartbeat());
            assert_eq!(v.verify(fr.raw, NOW), Verdict::Valid);
        }
        assert_eq!(v.streams(), 1);
    }

    #[test]
    fn bad_signature_and_unsigned() {
        let mut f = Framer::new(1, 191);
        let mut s = Signer::new(key());
        let mut v = Verifier::new(key(), 8);
        let good = signed(&mut f, &mut s, 2, NOW);
        // Any bit of the signed content or of the signature itself.
        for byte in [4, 5, 10, good.len() - 8, good.len() - 1] {
            let mut d = good.clone();
            d[byte] ^= 0x01;
            assert_eq!(v.verify(&d, NOW), Verdict::BadSignature, "byte {byte}");
        }
        // Another key.
        let other = SigningKey::new([7; 32]);
        let mut s2 = Signer::new(other);
        let d = signed(&mut f, &mut s2, 2, NOW);
        assert_eq!(v.verify(&d, NOW), Verdict::BadSignature);
        // Rejected frames leave no stream behind: the good frame is still new.
        assert_eq!(v.streams(), 0);
        assert_eq!(v.verify(&good, NOW), Verdict::Valid);
        let mut plain = Vec::new();
        f.encode(&heartbeat(), &mut plain);
        assert_eq!(v.verify(&plain, NOW), Verdict::Unsigned);
        let mut v1 = Vec::new();
        mavlink::write_v1_msg(&mut v1, mavlink::MavHeader::default(), &heartbeat()).unwrap();
        assert_eq!(v.verify(&v1, NOW), Verdict::Unsigned);
    }

    #[test]
    fn replay_rules() {
        let mut f = Framer::new(1, 191);
        let mut s = Signer::new(key());
        let mut v = Verifier::new(key(), 8);
        let a = signed(&mut f, &mut s, 2, NOW);
        let b = signed(&mut f, &mut s, 2, NOW + 10);
        assert_eq!(v.verify(&b, NOW), Verdict::Valid);
        // The same frame again, and an older one of the same stream.
        assert_eq!(v.verify(&b, NOW), Verdict::Replay);
        assert_eq!(v.verify(&a, NOW), Verdict::Replay);
        // Another link id is another stream.
        // (The signer is monotonic: asked for NOW - 1000, it stamps NOW + 11.)
        let c = signed(&mut f, &mut s, 1, NOW - 1000);
        assert_eq!(v.verify(&c, NOW), Verdict::Valid);
        let newest = NOW + 11;
        // A new stream a little over a minute old is refused; just under, accepted.
        let mut g = Framer::new(9, 9);
        let mut s_old = Signer::new(key());
        let old = signed(&mut g, &mut s_old, 1, newest - NEW_STREAM_WINDOW - 1);
        assert_eq!(v.verify(&old, NOW), Verdict::Replay);
        let mut s_ok = Signer::new(key());
        let ok = signed(&mut g, &mut s_ok, 2, newest - NEW_STREAM_WINDOW);
        assert_eq!(v.verify(&ok, NOW), Verdict::Valid);
        // The local clock counts as "newest seen" too.
        let mut v2 = Verifier::new(key(), 8);
        assert_eq!(v2.verify(&a, NOW + NEW_STREAM_WINDOW + 1), Verdict::Replay);
    }

    #[test]
    fn stream_table_is_bounded() {
        let mut s = Signer::new(key());
        let mut v = Verifier::new(key(), 4);
        for sys in 1..=10u8 {
            let d = signed(&mut Framer::new(sys, 1), &mut s, 1, NOW);
            assert_eq!(v.verify(&d, NOW), Verdict::Valid);
            assert!(v.streams() <= 4);
        }
        assert_eq!(v.streams(), 4);
        assert_eq!(v.evicted, 6);
        // The newest streams are kept: a replay of system 10 is still caught.
        let mut f = Framer::new(10, 1);
        let mut s_old = Signer::new(key());
        let d = signed(&mut f, &mut s_old, 1, NOW);
        assert_eq!(v.verify(&d, NOW), Verdict::Replay);
    }

    /// Arbitrary bytes (claimed signed, any flags, any length) never panic and never verify.
    #[test]
    fn random_frames_never_verify() {
        let mut x: u64 = 0x2545_F491_4F6C_DD1D;
        let mut next = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        let mut v = Verifier::new(key(), 4);
        let mut buf = Vec::new();
        for _ in 0..100_000 {
            let n = (next() % 300) as usize;
            buf.clear();
            buf.extend((0..n).map(|_| next() as u8));
            if n > 3 {
                buf[0] = mavlink::MAV_STX_V2;
                buf[2] |= 0x01;
            }
            let verdict = v.verify(&buf, NOW);
            assert_ne!(verdict, Verdict::Valid);
            assert_ne!(verdict, Verdict::Replay);
        }
        assert_eq!(v.streams(), 0);
    }

    #[test]
    fn stripped_for_the_tlog() {
        let mut f = Framer::new(1, 191);
        let mut s = Signer::new(key());
        let d = signed(&mut f, &mut s, 2, NOW);
        let mut out = Vec::new();
        strip_signature(&d, MavMessage::extra_crc(0), &mut out);
        assert_eq!(out.len(), d.len() - SIGNATURE_LEN);
        let mut c = DecodeCounters::default();
        let fr = decode(&out, &mut c).next().unwrap().unwrap();
        assert!(!fr.signed);
        assert_eq!(fr.msg, heartbeat());
    }

    /// A frame signed by pymavlink 2.4.50 (`tests/fixtures/signing/make_fixture.py`, which
    /// records the key, link id and timestamp it used) verifies here.
    #[test]
    fn pymavlink_fixture_verifies() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/signing");
        let key = SigningKey::load(&dir.join("key.hex")).unwrap();
        let text = std::fs::read_to_string(dir.join("pymavlink_signed.hex")).unwrap();
        let mut frames = Vec::new();
        for line in text.lines().filter(|l| !l.trim().is_empty()) {
            let l = line.trim();
            let bytes: Vec<u8> = (0..l.len() / 2)
                .map(|i| u8::from_str_radix(&l[2 * i..2 * i + 2], 16).unwrap())
                .collect();
            frames.push(bytes);
        }
        assert!(frames.len() >= 2, "fixture holds at least two frames");
        let mut v = Verifier::new(key, 8);
        for d in &frames {
            let mut c = DecodeCounters::default();
            let fr = decode(d, &mut c).next().unwrap().unwrap();
            assert!(fr.signed);
            // Its own timestamp as the local clock: the fixture's age does not matter.
            let t = u64::from_le_bytes([
                d[d.len() - 12],
                d[d.len() - 11],
                d[d.len() - 10],
                d[d.len() - 9],
                d[d.len() - 8],
                d[d.len() - 7],
                0,
                0,
            ]);
            assert_eq!(v.verify(fr.raw, t), Verdict::Valid, "{fr:?}");
        }
        // And replayed, it is a replay.
        assert_eq!(v.verify(&frames[0], 0), Verdict::Replay);
        // With another key it is a forgery.
        let mut w = Verifier::new(SigningKey::new([0; 32]), 8);
        assert_eq!(w.verify(&frames[0], 0), Verdict::BadSignature);
    }
}
