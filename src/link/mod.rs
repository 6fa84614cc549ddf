//! The MAVLink edge: sockets, framing, tlogs and the one place where MAVLink units and frames
//! are converted to the core's SI/NED/FRD values (SPEC §1, §8).
//!
//! - [`endpoint`]: `udpin:HOST:PORT` / `udpout:HOST:PORT` addresses.
//! - [`udp`]: [`UdpLink`], a tokio UDP socket that remembers several peers.
//! - [`codec`]: [`Framer`] (MAVLink 2 out) and [`decode`] (MAVLink 1 and 2 in, resynchronising).
//! - [`signing`]: MAVLink 2 signing: key, signer, verifier with the replay rule.
//! - [`tlog`]: pymavlink-compatible telemetry logs.
//! - [`convert`]: MAVLink messages ↔ [`crate::flight::state::State`], actuators, ESC telemetry.
//!
//! Messages are the `ardupilotmega` dialect's (it includes `common`), used as they are.
pub mod channels;
pub mod codec;
pub mod convert;
pub mod endpoint;
pub mod gcs;
pub mod signing;
pub mod tlog;
pub mod udp;

pub use codec::{decode, DecodeCounters, DecodeError, Frame, Framer};
pub use endpoint::{Endpoint, EndpointError};
pub use mavlink::dialects::ardupilotmega as dialect;
pub use mavlink::dialects::ardupilotmega::MavMessage;
pub use mavlink::{MavHeader, MavlinkVersion};
pub use signing::{LinkName, SigningConfig, SigningCounters, SigningKey};
pub use tlog::{read_tlog, Tlog};
pub use udp::{LinkCounters, UdpLink, RECV_BUFFER_LEN};
