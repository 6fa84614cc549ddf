//! Pure builders for the small messages both programs send to ground stations and peers.
use super::dialect::{
    MavCmd, MavParamType, MavProtocolCapability, MavResult, MavSeverity, AUTOPILOT_VERSION_DATA,
    COMMAND_ACK_DATA, MESSAGE_INTERVAL_DATA, NAMED_VALUE_FLOAT_DATA, NAMED_VALUE_INT_DATA,
    PARAM_VALUE_DATA, STATUSTEXT_DATA,
};
use super::MavMessage;
use mavlink::types::CharArray;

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

/// COMMAND_ACK to the sender of the command (`to`: its system and component).
pub fn command_ack_to(
    command: MavCmd,
    result: MavResult,
    progress: u8,
    to: (u8, u8),
) -> MavMessage {
    MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
        command,
        result,
        progress,
        result_param2: 0,
        target_system: to.0,
        target_component: to.1,
    })
}

/// PARAM_VALUE: every parameter goes as REAL32 (`config::params`, "Encoding").
pub fn param_value(name: &str, value: f32, index: usize, count: usize) -> MavMessage {
    MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
        param_value: value,
        param_count: count.min(u16::MAX as usize) as u16,
        param_index: index.min(u16::MAX as usize) as u16,
        param_id: truncate(name, 16).into(),
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    })
}

/// A parameter name as received: up to the first NUL, or all 16 bytes; None if not UTF-8.
pub fn param_name(id: &CharArray<16>) -> Option<&str> {
    id.to_str().ok()
}

/// What the daemon can do, for AUTOPILOT_VERSION: MAVLink 2, local NED set-points, flight
/// termination; parameters REAL32 only, so C-cast and byte-wise agree (the C-cast bit says so).
pub fn capabilities() -> MavProtocolCapability {
    MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2
        | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
        | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
}

/// AUTOPILOT_VERSION with this crate's version (major, minor, patch; type "dev").
pub fn autopilot_version(capabilities: MavProtocolCapability) -> MavMessage {
    let v = |s: &str| s.parse::<u32>().unwrap_or(0).min(255);
    let version = (v(env!("CARGO_PKG_VERSION_MAJOR")) << 24)
        | (v(env!("CARGO_PKG_VERSION_MINOR")) << 16)
        | (v(env!("CARGO_PKG_VERSION_PATCH")) << 8);
    MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
        capabilities,
        uid: 0,
        flight_sw_version: version,
        middleware_sw_version: 0,
        os_sw_version: 0,
        board_version: 0,
        vendor_id: 0,
        product_id: 0,
        flight_custom_version: [0; 8],
        middleware_custom_version: [0; 8],
        os_custom_version: [0; 8],
        uid2: [0; 18],
    })
}

/// MESSAGE_INTERVAL: -1 disabled, else the interval in µs.
pub fn message_interval(message_id: u32, interval_us: i32) -> MavMessage {
    MavMessage::MESSAGE_INTERVAL(MESSAGE_INTERVAL_DATA {
        interval_us,
        message_id: message_id.min(u16::MAX as u32) as u16,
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
