//! Pure builders for the small messages both programs send to ground stations and peers.
use super::dialect::{
    MavCmd, MavResult, MavSeverity, COMMAND_ACK_DATA, NAMED_VALUE_FLOAT_DATA, NAMED_VALUE_INT_DATA,
    STATUSTEXT_DATA,
};
use super::MavMessage;

/// STATUSTEXT holds 50 characters; longer texts are cut at a character boundary.
pub fn status_text(severity: MavSeverity, text: &str) -> MavMessage {
    MavMessage::STATUSTEXT(STATUSTEXT_DATA {
        severity,
        text: truncate(text, 50).into(),
        id: 0,
        chunk_seq: 0,
    })
}

/// NAMED_VALUE_FLOAT; names hold 10 characters.
pub fn named_float(time_us: u64, name: &str, value: f64) -> MavMessage {
    MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
        time_boot_ms: super::convert::boot_ms(time_us),
        value: value as f32,
        name: truncate(name, 10).into(),
    })
}

/// NAMED_VALUE_INT, saturating at i32::MAX; names hold 10 characters.
pub fn named_int(time_us: u64, name: &str, value: u64) -> MavMessage {
    MavMessage::NAMED_VALUE_INT(NAMED_VALUE_INT_DATA {
        time_boot_ms: super::convert::boot_ms(time_us),
        value: value.min(i32::MAX as u64) as i32,
        name: truncate(name, 10).into(),
    })
}

pub fn command_ack(command: MavCmd, result: MavResult) -> MavMessage {
    MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
        command,
        result,
        progress: 0,
        result_param2: 0,
        target_system: 0,
        target_component: 0,
    })
}

pub fn truncate(s: &str, n: usize) -> &str {
    let mut end = s.len().min(n);
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    &s[..end]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn texts_and_names_are_cut_to_their_fields() {
        let long = "é".repeat(40);
        match status_text(MavSeverity::MAV_SEVERITY_INFO, &long) {
            MavMessage::STATUSTEXT(s) => assert!(s.text.len() <= 50),
            m => panic!("{m:?}"),
        }
        match named_int(5_000, "a_very_long_name", u64::MAX) {
            MavMessage::NAMED_VALUE_INT(n) => {
                assert_eq!(n.value, i32::MAX);
                assert_eq!(n.time_boot_ms, 5);
            }
            m => panic!("{m:?}"),
        }
        assert_eq!(truncate("abc", 10), "abc");
        assert_eq!(truncate("aé", 2), "a");
    }
}
