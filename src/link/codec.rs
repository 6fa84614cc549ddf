//! MAVLink framing: [`Framer`] writes MAVLink 2 frames, signed or not; [`decode`] splits a
//! datagram into frames.
//!
//! This decoder, not the `mavlink` crate's reader, because it sees every rejected frame and
//! says why (the crate's reader skips them silently), which the counters need (SPEC §8).
//!
//! The decoder accepts MAVLink 1 and 2 (pymavlink sends v1 unless `MAVLINK20=1`). It never
//! panics on garbage and resynchronises on the next start marker: a rejected candidate is retried
//! from its second byte, so a real frame hidden behind a spurious marker is not lost. A rejected
//! candidate is only blamed (bad CRC, unknown id, truncated, …) if no valid frame starts inside
//! it; otherwise its bytes are counted as garbage.
//!
//! Signed MAVLink 2 frames are decoded whole (trailer included in [`Frame::raw`]) and counted in
//! [`DecodeCounters::frames_signed`]; whether the signature is good is for
//! [`super::signing::Verifier`] to say, which the program's policy applies (`app::wire`).
//!
//! The only incompatibility flag the MAVLink 2 specification defines is `IFLAG_SIGNED` (0x01;
//! mavlink.io, "Packet Serialization", incompat_flags). The `mavlink` crate also knows a
//! `IFLAG_SYSID32` (0x02, a 4-byte system id) that is not in the specification: such frames, like
//! any other unknown flag, are rejected and counted in `bad_flags`, as the specification requires.
use mavlink::{calculate_crc, MavHeader, MavlinkVersion, Message};

use super::signing::Signer;
use super::MavMessage;

const STX_V1: u8 = mavlink::MAV_STX;
const STX_V2: u8 = mavlink::MAV_STX_V2;
/// Marker + header, MAVLink 1 and 2.
const HEADER_V1: usize = 6;
const HEADER_V2: usize = 10;
const CHECKSUM: usize = 2;
const SIGNATURE: usize = 13;
const IFLAG_SIGNED: u8 = 0x01;
const MAX_PAYLOAD: usize = 255;
/// Largest frame either version can produce.
pub const MAX_FRAME_LEN: usize = HEADER_V2 + MAX_PAYLOAD + CHECKSUM + SIGNATURE;

/// Writes MAVLink 2 frames as one sender (system, component) with its own sequence counter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Framer {
    pub system_id: u8,
    pub component_id: u8,
    /// Sequence number of the next frame.
    pub seq: u8,
}

impl Framer {
    pub fn new(system_id: u8, component_id: u8) -> Self {
        Self {
            system_id,
            component_id,
            seq: 0,
        }
    }

    /// Replaces `out` with one MAVLink 2 frame (unsigned) and advances the sequence number.
    /// Reuses `out`'s allocation: once it has [`MAX_FRAME_LEN`] capacity it never allocates.
    pub fn encode(&mut self, msg: &MavMessage, out: &mut Vec<u8>) {
        self.write(msg, out, 0);
    }

    /// As [`encode`](Self::encode), signed by `signer` for link id `link_id` at signing time `now`
    /// (10 µs units since 2015, see [`super::signing::timestamp_from_unix_us`]).
    pub fn encode_signed(
        &mut self,
        msg: &MavMessage,
        out: &mut Vec<u8>,
        signer: &mut Signer,
        link_id: u8,
        now: u64,
    ) {
        self.write(msg, out, IFLAG_SIGNED);
        out.resize(out.len() + SIGNATURE, 0);
        signer.sign(out, link_id, now);
    }

    fn write(&mut self, msg: &MavMessage, out: &mut Vec<u8>, flags: u8) {
        out.clear();
        out.resize(HEADER_V2 + MAX_PAYLOAD + CHECKSUM, 0);
        // `ser` truncates trailing zero bytes of the payload, as MAVLink 2 requires.
        let len = msg.ser(
            MavlinkVersion::V2,
            &mut out[HEADER_V2..HEADER_V2 + MAX_PAYLOAD],
        );
        let id = msg.message_id().to_le_bytes();
        out[..HEADER_V2].copy_from_slice(&[
            STX_V2,
            len as u8,
            flags, // incompatibility flags: the CRC covers them
            0,     // compatibility flags
            self.seq,
            self.system_id,
            self.component_id,
            id[0],
            id[1],
            id[2],
        ]);
        let end = HEADER_V2 + len;
        let crc = calculate_crc(&out[1..end], MavMessage::extra_crc(msg.message_id()));
        out[end..end + CHECKSUM].copy_from_slice(&crc.to_le_bytes());
        out.truncate(end + CHECKSUM);
        self.seq = self.seq.wrapping_add(1);
    }

    /// The header the next [`encode`](Self::encode) will write.
    pub fn header(&self) -> MavHeader {
        MavHeader {
            system_id: self.system_id.into(),
            component_id: self.component_id,
            sequence: self.seq,
        }
    }
}

/// One decoded frame, borrowing its raw bytes from the datagram (for the tlog).
#[derive(Debug, Clone)]
pub struct Frame<'a> {
    pub raw: &'a [u8],
    pub header: MavHeader,
    pub version: MavlinkVersion,
    pub signed: bool,
    pub msg: MavMessage,
}

#[derive(Debug, thiserror::Error)]
pub enum DecodeError {
    /// Bytes that belong to no frame (no start marker, or a marker that led nowhere).
    #[error("{bytes} garbage bytes")]
    Garbage { bytes: usize },
    #[error("bad CRC on message id {msg_id}")]
    BadCrc { msg_id: u32 },
    #[error("unknown message id {msg_id}")]
    UnknownId { msg_id: u32 },
    #[error("truncated frame: {available} of {needed} bytes")]
    Truncated { needed: usize, available: usize },
    #[error("unsupported MAVLink 2 incompatibility flags {flags:#04x}")]
    BadFlags { flags: u8 },
    /// The CRC matched but the payload did not parse (e.g. an out-of-range enum value).
    #[error("invalid payload for message id {msg_id}: {source}")]
    Invalid {
        msg_id: u32,
        #[source]
        source: mavlink::error::ParserError,
    },
}

/// Running totals, accumulated over any number of datagrams. Every byte ends up in exactly one
/// of: an accepted frame, `garbage_bytes` or `rejected_bytes`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DecodeCounters {
    pub frames_ok: u64,
    /// Of `frames_ok`, how many were MAVLink 1.
    pub frames_v1: u64,
    /// Of `frames_ok`, how many carried a MAVLink 2 signature (checked by the caller's policy).
    pub frames_signed: u64,
    pub garbage_bytes: u64,
    /// Bytes of the rejected candidates counted below.
    pub rejected_bytes: u64,
    pub crc_errors: u64,
    pub unknown_ids: u64,
    pub truncated: u64,
    pub bad_flags: u64,
    pub invalid_payloads: u64,
}

impl DecodeCounters {
    /// All rejected candidates, whatever the reason.
    pub fn errors(&self) -> u64 {
        self.crc_errors + self.unknown_ids + self.truncated + self.bad_flags + self.invalid_payloads
    }
}

/// Iterates over the frames and errors in one datagram. Drive it to the end: counters are
/// updated as items are produced.
pub fn decode<'a, 'c>(datagram: &'a [u8], counters: &'c mut DecodeCounters) -> Decoder<'a, 'c> {
    Decoder {
        buf: datagram,
        pos: 0,
        garbage_run: 0,
        pending: None,
        queued: None,
        counters,
    }
}

pub struct Decoder<'a, 'c> {
    buf: &'a [u8],
    pos: usize,
    /// Discarded bytes not yet reported as [`DecodeError::Garbage`].
    garbage_run: usize,
    /// The outermost rejected candidate, awaiting its verdict.
    pending: Option<Pending>,
    /// An item held back while the garbage before it is reported.
    queued: Option<Result<Frame<'a>, DecodeError>>,
    counters: &'c mut DecodeCounters,
}

struct Pending {
    start: usize,
    /// End of the candidate's claimed span, capped at the datagram's end.
    end: usize,
    garbage_before: usize,
    error: DecodeError,
}

enum Probe {
    Frame {
        len: usize,
        version: MavlinkVersion,
        signed: bool,
        msg_id: u32,
    },
    /// Not a frame; `len` is how far the candidate claimed to extend.
    Reject { error: DecodeError, len: usize },
}

impl<'a> Iterator for Decoder<'a, '_> {
    type Item = Result<Frame<'a>, DecodeError>;

    fn next(&mut self) -> Option<Self::Item> {
        if let Some(item) = self.queued.take() {
            return Some(item);
        }
        let len = self.buf.len();
        loop {
            if self.pending.as_ref().is_some_and(|p| self.pos >= p.end) {
                if let Some(p) = self.pending.take() {
                    return Some(self.commit(p));
                }
            }
            if self.pos >= len {
                let bytes = std::mem::take(&mut self.garbage_run);
                if bytes == 0 {
                    return None;
                }
                self.counters.garbage_bytes += bytes as u64;
                return Some(Err(DecodeError::Garbage { bytes }));
            }
            // Don't search past a pending candidate's end, so it is judged in order.
            let limit = self.pending.as_ref().map_or(len, |p| p.end);
            match find_marker(&self.buf[self.pos..limit]) {
                Some(off) => {
                    self.garbage_run += off;
                    self.pos += off;
                }
                None => {
                    self.garbage_run += limit - self.pos;
                    self.pos = limit;
                    continue;
                }
            }
            match probe(&self.buf[self.pos..]) {
                Probe::Frame {
                    len: flen,
                    version,
                    signed,
                    msg_id,
                } => {
                    // A valid frame inside a pending candidate proves the candidate spurious;
                    // its bytes stay in the garbage run.
                    self.pending = None;
                    let raw = &self.buf[self.pos..self.pos + flen];
                    self.pos += flen;
                    let item = self.frame(raw, version, signed, msg_id);
                    return Some(self.emit(item));
                }
                Probe::Reject { error, len: clen } => {
                    if self.pending.is_none() {
                        self.pending = Some(Pending {
                            start: self.pos,
                            end: (self.pos + clen).min(len),
                            garbage_before: self.garbage_run,
                            error,
                        });
                    }
                    self.garbage_run += 1;
                    self.pos += 1;
                }
            }
        }
    }
}

impl<'a> Decoder<'a, '_> {
    fn frame(
        &mut self,
        raw: &'a [u8],
        version: MavlinkVersion,
        signed: bool,
        msg_id: u32,
    ) -> Result<Frame<'a>, DecodeError> {
        let (hlen, seq, sys, comp) = match version {
            MavlinkVersion::V1 => (HEADER_V1, raw[2], raw[3], raw[4]),
            MavlinkVersion::V2 => (HEADER_V2, raw[4], raw[5], raw[6]),
        };
        let payload = &raw[hlen..hlen + usize::from(raw[1])];
        match MavMessage::parse(version, msg_id, payload) {
            Ok(msg) => {
                let c = &mut *self.counters;
                c.frames_ok += 1;
                c.frames_v1 += u64::from(version == MavlinkVersion::V1);
                c.frames_signed += u64::from(signed);
                Ok(Frame {
                    raw,
                    header: MavHeader {
                        system_id: sys.into(),
                        component_id: comp,
                        sequence: seq,
                    },
                    version,
                    signed,
                    msg,
                })
            }
            Err(source) => {
                self.counters.invalid_payloads += 1;
                self.counters.rejected_bytes += raw.len() as u64;
                Err(DecodeError::Invalid { msg_id, source })
            }
        }
    }

    /// The pending candidate was a real (bad) frame: blame it, after the garbage before it.
    fn commit(&mut self, p: Pending) -> Result<Frame<'a>, DecodeError> {
        let c = &mut *self.counters;
        match p.error {
            DecodeError::BadCrc { .. } => c.crc_errors += 1,
            DecodeError::UnknownId { .. } => c.unknown_ids += 1,
            DecodeError::Truncated { .. } => c.truncated += 1,
            DecodeError::BadFlags { .. } => c.bad_flags += 1,
            DecodeError::Garbage { .. } | DecodeError::Invalid { .. } => {}
        }
        c.rejected_bytes += (p.end - p.start) as u64;
        self.garbage_run = p.garbage_before;
        self.emit(Err(p.error))
    }

    /// Reports pending garbage first, holding `item` back for the next call.
    fn emit(&mut self, item: Result<Frame<'a>, DecodeError>) -> Result<Frame<'a>, DecodeError> {
        let bytes = std::mem::take(&mut self.garbage_run);
        if bytes == 0 {
            return item;
        }
        self.counters.garbage_bytes += bytes as u64;
        self.queued = Some(item);
        Err(DecodeError::Garbage { bytes })
    }
}

fn find_marker(bytes: &[u8]) -> Option<usize> {
    bytes.iter().position(|&b| b == STX_V1 || b == STX_V2)
}

/// Checks the candidate frame at the start of `b` (which begins with a marker).
fn probe(b: &[u8]) -> Probe {
    let v2 = b[0] == STX_V2;
    let truncated = |needed: usize| Probe::Reject {
        error: DecodeError::Truncated {
            needed,
            available: b.len(),
        },
        len: needed,
    };
    let hlen = if v2 { HEADER_V2 } else { HEADER_V1 };
    if b.len() < 3 {
        return truncated(hlen + CHECKSUM);
    }
    let plen = usize::from(b[1]);
    let flags = if v2 { b[2] } else { 0 };
    let signed = flags & IFLAG_SIGNED != 0;
    let len = hlen + plen + CHECKSUM + if signed { SIGNATURE } else { 0 };
    if flags & !IFLAG_SIGNED != 0 {
        let error = DecodeError::BadFlags { flags };
        return Probe::Reject { error, len };
    }
    if b.len() < len {
        return truncated(len);
    }
    let msg_id = if v2 {
        u32::from_le_bytes([b[7], b[8], b[9], 0])
    } else {
        u32::from(b[5])
    };
    let extra = MavMessage::extra_crc(msg_id);
    // `extra_crc` answers 0 for unknown ids, but 0 is also a real CRC_EXTRA.
    if extra == 0 && MavMessage::default_message_from_id(msg_id).is_none() {
        let error = DecodeError::UnknownId { msg_id };
        return Probe::Reject { error, len };
    }
    let crc_at = hlen + plen;
    let expected = u16::from_le_bytes([b[crc_at], b[crc_at + 1]]);
    if calculate_crc(&b[1..crc_at], extra) != expected {
        let error = DecodeError::BadCrc { msg_id };
        return Probe::Reject { error, len };
    }
    let version = if v2 {
        MavlinkVersion::V2
    } else {
        MavlinkVersion::V1
    };
    Probe::Frame {
        len,
        version,
        signed,
        msg_id,
    }
}

/// Length of the frame at the start of `b` as its header claims, if the header is there.
/// For readers of stored frames (tlogs), where frames are not resynchronised.
pub fn frame_len(b: &[u8]) -> Option<usize> {
    match *b {
        [STX_V1, plen, ..] => Some(HEADER_V1 + usize::from(plen) + CHECKSUM),
        [STX_V2, plen, flags, ..] => {
            let sig = if flags & IFLAG_SIGNED != 0 {
                SIGNATURE
            } else {
                0
            };
            Some(HEADER_V2 + usize::from(plen) + CHECKSUM + sig)
        }
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::dialect::{HEARTBEAT_DATA, ODOMETRY_DATA};

    fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 7,
            mavtype: crate::link::dialect::MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            autopilot: crate::link::dialect::MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: crate::link::dialect::MavModeFlag::empty(),
            system_status: crate::link::dialect::MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    fn odometry() -> MavMessage {
        MavMessage::ODOMETRY(ODOMETRY_DATA {
            time_usec: 123_456,
            x: 1.0,
            q: [1.0, 0.0, 0.0, 0.0],
            ..Default::default()
        })
    }

    fn collect<'a>(d: &'a [u8], c: &mut DecodeCounters) -> Vec<Result<Frame<'a>, String>> {
        decode(d, c).map(|r| r.map_err(|e| e.to_string())).collect()
    }

    /// Simple deterministic generator, so the fuzz test needs no extra crate.
    struct XorShift(u64);
    impl XorShift {
        fn next(&mut self) -> u64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            self.0
        }
        fn byte(&mut self) -> u8 {
            (self.next() >> 32) as u8
        }
    }

    #[test]
    fn encode_round_trips_and_counts_seq() {
        let mut f = Framer::new(1, 191);
        let mut out = Vec::with_capacity(MAX_FRAME_LEN);
        let cap = out.capacity();
        let mut c = DecodeCounters::default();
        for i in 0..300u32 {
            let msg = if i % 2 == 0 { heartbeat() } else { odometry() };
            f.encode(&msg, &mut out);
            assert_eq!(out.capacity(), cap, "no reallocation");
            assert_eq!(frame_len(&out), Some(out.len()));
            let frames: Vec<_> = decode(&out, &mut c).collect();
            assert_eq!(frames.len(), 1);
            let fr = frames.into_iter().next().unwrap().unwrap();
            assert_eq!(fr.header.sequence, i as u8);
            assert_eq!(fr.header.system_id, 1);
            assert_eq!(fr.header.component_id, 191);
            assert_eq!(fr.version, MavlinkVersion::V2);
            assert_eq!(fr.msg, msg);
            assert_eq!(fr.raw, &out[..]);
        }
        assert_eq!(c.frames_ok, 300);
        assert_eq!(f.seq, 300u32 as u8);
    }

    #[test]
    fn matches_the_crate_writer() {
        let msg = odometry();
        let mut ours = Vec::new();
        let mut f = Framer::new(1, 1);
        f.seq = 9;
        let header = f.header();
        f.encode(&msg, &mut ours);
        let mut theirs = Vec::new();
        mavlink::write_v2_msg(&mut theirs, header, &msg).unwrap();
        assert_eq!(ours, theirs);
    }

    #[test]
    fn decodes_mavlink1() {
        let mut v1 = Vec::new();
        let h = MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 4,
        };
        mavlink::write_v1_msg(&mut v1, h, &heartbeat()).unwrap();
        let mut c = DecodeCounters::default();
        let got = collect(&v1, &mut c);
        assert_eq!(got.len(), 1);
        let f = got[0].as_ref().unwrap();
        assert_eq!(f.version, MavlinkVersion::V1);
        assert_eq!(f.header, h);
        assert_eq!(f.msg, heartbeat());
        assert_eq!((c.frames_ok, c.frames_v1), (1, 1));
    }

    #[test]
    fn classifies_errors() {
        let mut f = Framer::new(1, 1);
        let mut good = Vec::new();
        f.encode(&heartbeat(), &mut good);

        // Bit flip in the payload: CRC.
        let mut bad = good.clone();
        bad[12] ^= 0x10;
        let mut c = DecodeCounters::default();
        let got = collect(&bad, &mut c);
        assert!(got[0].as_ref().unwrap_err().contains("CRC"), "{got:?}");
        assert_eq!(c.crc_errors, 1);
        assert_eq!(c.rejected_bytes, bad.len() as u64);
        assert_eq!(c.garbage_bytes, 0);

        // Cut short: truncated.
        let mut c = DecodeCounters::default();
        let got = collect(&good[..good.len() - 3], &mut c);
        assert_eq!(got.len(), 1);
        assert!(got[0].as_ref().unwrap_err().contains("truncated"));
        assert_eq!(c.truncated, 1);

        // Unknown id (the CRC can't be checked without CRC_EXTRA).
        let mut unk = good.clone();
        unk[7..10].copy_from_slice(&[0xAB, 0xCD, 0xEF]);
        let mut c = DecodeCounters::default();
        let got = collect(&unk, &mut c);
        assert!(got[0].as_ref().unwrap_err().contains("unknown"));
        assert_eq!(c.unknown_ids, 1);

        // Unknown incompatibility flag.
        let mut flg = good.clone();
        flg[2] = 0x04;
        let mut c = DecodeCounters::default();
        collect(&flg, &mut c);
        assert_eq!(c.bad_flags, 1);

        // IFLAG_SYSID32 (the `mavlink` crate's, not in the MAVLink 2 specification): unknown too.
        let mut flg = good.clone();
        flg[2] = mavlink::consts::v2::IFLAG_SYSID32;
        let mut c = DecodeCounters::default();
        collect(&flg, &mut c);
        assert_eq!((c.bad_flags, c.frames_ok), (1, 0));

        // Valid CRC but an enum out of range: invalid payload, whole frame skipped.
        let mut inv = good.clone();
        inv[HEADER_V2 + 5] = 200; // MAV_AUTOPILOT
        let end = inv.len() - 2;
        let crc = calculate_crc(&inv[1..end], MavMessage::extra_crc(0));
        inv[end..].copy_from_slice(&crc.to_le_bytes());
        let mut c = DecodeCounters::default();
        let got = collect(&inv, &mut c);
        assert_eq!(got.len(), 1);
        assert!(got[0].as_ref().unwrap_err().contains("invalid"), "{got:?}");
        assert_eq!(c.invalid_payloads, 1);
    }

    #[test]
    fn spurious_marker_before_a_frame_is_garbage() {
        let mut f = Framer::new(1, 1);
        let mut good = Vec::new();
        f.encode(&heartbeat(), &mut good);
        // A v2 marker claiming a long payload swallows the real frame; it must still be found.
        let mut d = vec![0x00, STX_V2, 200, 0, 0, 7];
        d.extend_from_slice(&good);
        let mut c = DecodeCounters::default();
        let got = collect(&d, &mut c);
        assert_eq!(got.len(), 2, "{got:?}");
        assert_eq!(got[0].as_ref().unwrap_err(), "6 garbage bytes");
        assert_eq!(got[1].as_ref().unwrap().msg, heartbeat());
        assert_eq!(c.garbage_bytes, 6);
        assert_eq!(c.errors(), 0);
    }

    #[test]
    fn signed_frames_are_accepted() {
        let mut f = Framer::new(1, 1);
        let mut d = Vec::new();
        f.encode(&heartbeat(), &mut d);
        d[2] = IFLAG_SIGNED;
        let end = d.len() - 2;
        let crc = calculate_crc(&d[1..end], MavMessage::extra_crc(0));
        d[end..].copy_from_slice(&crc.to_le_bytes());
        d.extend_from_slice(&[0u8; SIGNATURE]);
        let mut c = DecodeCounters::default();
        let got = collect(&d, &mut c);
        assert!(got[0].as_ref().unwrap().signed);
        assert_eq!(got[0].as_ref().unwrap().raw.len(), d.len());
        assert_eq!(c.frames_signed, 1);
    }

    /// Random bytes, truncations and bit flips never panic, and every byte is accounted for.
    #[test]
    fn fuzz_never_panics() {
        let mut rng = XorShift(0x9E37_79B9_7F4A_7C15);
        let mut f = Framer::new(1, 1);
        let mut frames = Vec::new();
        for m in [heartbeat(), odometry()] {
            let mut v = Vec::new();
            f.encode(&m, &mut v);
            frames.push(v);
            let mut v1 = Vec::new();
            mavlink::write_v1_msg(&mut v1, MavHeader::default(), &heartbeat()).unwrap();
            frames.push(v1);
        }
        let check = |d: &[u8]| {
            let mut c = DecodeCounters::default();
            let mut ok_bytes = 0u64;
            for fr in decode(d, &mut c).flatten() {
                ok_bytes += fr.raw.len() as u64;
            }
            assert_eq!(
                ok_bytes + c.garbage_bytes + c.rejected_bytes,
                d.len() as u64
            );
            c
        };
        let mut seen = DecodeCounters::default();
        for _ in 0..3000 {
            let n = (rng.next() % 600) as usize;
            let mut d: Vec<u8> = (0..n).map(|_| rng.byte()).collect();
            // Salt with markers so the candidate paths run often.
            for _ in 0..(n / 16) {
                let i = (rng.next() as usize) % n.max(1);
                if i < d.len() {
                    d[i] = if rng.next().is_multiple_of(2) {
                        STX_V1
                    } else {
                        STX_V2
                    };
                }
            }
            let c = check(&d);
            seen.garbage_bytes += c.garbage_bytes;
            seen.crc_errors += c.crc_errors;
            seen.truncated += c.truncated;
            seen.unknown_ids += c.unknown_ids;
            seen.bad_flags += c.bad_flags;
        }
        // The random phase really went down every rejection path.
        assert!(
            seen.garbage_bytes > 0 && seen.crc_errors > 0 && seen.truncated > 0,
            "{seen:?}"
        );
        assert!(seen.unknown_ids > 0 && seen.bad_flags > 0, "{seen:?}");
        for fr in &frames {
            for cut in 0..fr.len() {
                let c = check(&fr[..cut]);
                assert_eq!(c.frames_ok, 0);
            }
            for bit in 0..fr.len() * 8 {
                let mut d = fr.clone();
                d[bit / 8] ^= 1 << (bit % 8);
                check(&d);
                // The same flipped frame followed by a good one: the good one survives.
                d.extend_from_slice(fr);
                let c = check(&d);
                assert!(c.frames_ok >= 1, "lost the good frame after flip {bit}");
            }
        }
    }
}
