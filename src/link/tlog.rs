//! Telemetry logs in the standard tlog format (what pymavlink, MAVProxy and QGroundControl read):
//! each record is a big-endian u64 of UNIX-epoch microseconds followed by one raw frame.
//!
//! The wall time is passed in, so the writer itself never reads a clock.
use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::Path;

use super::codec::{decode, frame_len, DecodeCounters};
use super::MavMessage;

const FLUSH_EVERY_US: u64 = 1_000_000;

#[derive(Debug)]
pub struct Tlog {
    out: BufWriter<File>,
    last_flush_us: u64,
    records: u64,
}

impl Tlog {
    /// Creates (or truncates) the file at `path`.
    pub fn create(path: impl AsRef<Path>) -> io::Result<Self> {
        Ok(Self {
            out: BufWriter::with_capacity(64 * 1024, File::create(path)?),
            last_flush_us: 0,
            records: 0,
        })
    }

    /// Appends one record (buffered).
    pub fn record(&mut self, unix_us: u64, frame: &[u8]) -> io::Result<()> {
        self.out.write_all(&unix_us.to_be_bytes())?;
        self.out.write_all(frame)?;
        self.records += 1;
        Ok(())
    }

    pub fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }

    /// Flushes if at least a second of wall time has passed since the last flush (or the clock
    /// stepped back by as much). Returns whether it flushed.
    pub fn maybe_flush(&mut self, unix_us: u64) -> io::Result<bool> {
        if unix_us.abs_diff(self.last_flush_us) < FLUSH_EVERY_US {
            return Ok(false);
        }
        self.flush()?;
        self.last_flush_us = unix_us;
        Ok(true)
    }

    pub fn records(&self) -> u64 {
        self.records
    }
}

impl Drop for Tlog {
    fn drop(&mut self) {
        // BufWriter would flush too, but say something if the tail is lost.
        if let Err(e) = self.out.flush() {
            tracing::warn!("tlog: final flush failed: {e}");
        }
    }
}

/// Reads a tlog back into (UNIX µs, message) records. Meant for tests and tools: any malformed
/// record is an `InvalidData` error rather than skipped.
pub fn read_tlog(path: impl AsRef<Path>) -> io::Result<Vec<(u64, MavMessage)>> {
    let data = std::fs::read(path)?;
    let bad = |at: usize, what: &str| {
        io::Error::new(
            io::ErrorKind::InvalidData,
            format!("tlog: {what} at byte {at}"),
        )
    };
    let mut records = Vec::new();
    let mut pos = 0;
    let mut counters = DecodeCounters::default();
    while pos < data.len() {
        let stamp: [u8; 8] = data
            .get(pos..pos + 8)
            .and_then(|s| s.try_into().ok())
            .ok_or_else(|| bad(pos, "truncated timestamp"))?;
        pos += 8;
        let rest = &data[pos..];
        let len = frame_len(rest).ok_or_else(|| bad(pos, "no frame marker"))?;
        let frame = rest.get(..len).ok_or_else(|| bad(pos, "truncated frame"))?;
        let mut frames = decode(frame, &mut counters);
        let msg = match (frames.next(), frames.next()) {
            (Some(Ok(f)), None) if f.raw.len() == len => f.msg,
            (Some(Err(e)), _) => return Err(bad(pos, &e.to_string())),
            _ => return Err(bad(pos, "not exactly one frame")),
        };
        records.push((u64::from_be_bytes(stamp), msg));
        pos += len;
    }
    Ok(records)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::dialect::HEARTBEAT_DATA;
    use crate::link::Framer;

    #[test]
    fn writes_the_standard_layout() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.tlog");
        let mut framer = Framer::new(1, 1);
        let mut frame = Vec::new();
        framer.encode(
            &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
            &mut frame,
        );
        let mut t = Tlog::create(&path).unwrap();
        t.record(0x0102_0304_0506_0708, &frame).unwrap();
        t.flush().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[..8], &[1, 2, 3, 4, 5, 6, 7, 8]);
        assert_eq!(&bytes[8..], &frame[..]);
        assert_eq!(t.records(), 1);
    }

    #[test]
    fn flushes_about_once_a_second() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.tlog");
        let mut t = Tlog::create(&path).unwrap();
        let t0 = 1_700_000_000_000_000;
        assert!(t.maybe_flush(t0).unwrap());
        t.record(t0, &[0xFE, 0, 0, 0, 0, 0, 0, 0]).unwrap();
        assert!(!t.maybe_flush(t0 + 999_999).unwrap());
        assert_eq!(std::fs::metadata(&path).unwrap().len(), 0, "still buffered");
        assert!(t.maybe_flush(t0 + 1_000_000).unwrap());
        assert_eq!(std::fs::metadata(&path).unwrap().len(), 16);
        // A clock stepping back a long way still flushes.
        assert!(t.maybe_flush(t0 - 5_000_000).unwrap());
    }

    #[test]
    fn read_rejects_malformed() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.tlog");
        std::fs::write(&path, [0u8; 8 + 3]).unwrap();
        assert_eq!(
            read_tlog(&path).unwrap_err().kind(),
            io::ErrorKind::InvalidData
        );
        std::fs::write(&path, [0u8; 5]).unwrap();
        assert!(read_tlog(&path).is_err());
        std::fs::write(&path, []).unwrap();
        assert!(read_tlog(&path).unwrap().is_empty());
    }
}
