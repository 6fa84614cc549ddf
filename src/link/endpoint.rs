//! Link addresses as written in configuration files and on the command line.
//!
//! - `udpin:HOST:PORT`: bind `HOST:PORT` and listen; replies go to the peers heard from.
//!   Port 0 binds an ephemeral port.
//! - `udpout:HOST:PORT`: send to `HOST:PORT` from an ephemeral local port and receive the replies.
//!
//! IPv6 hosts are written in brackets: `udpin:[::1]:14550`.
use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum Endpoint {
    UdpIn { host: String, port: u16 },
    UdpOut { host: String, port: u16 },
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EndpointError {
    #[error("link address {0:?}: expected udpin:HOST:PORT or udpout:HOST:PORT")]
    Syntax(String),
    #[error("link address {0:?}: unknown scheme {1:?} (use udpin or udpout)")]
    Scheme(String, String),
    #[error("link address {0:?}: missing host")]
    Host(String),
    #[error("link address {0:?}: bad port {1:?} (0-65535)")]
    Port(String, String),
    #[error("link address {0:?}: udpout needs a non-zero port")]
    ZeroPort(String),
}

impl Endpoint {
    pub fn host(&self) -> &str {
        match self {
            Self::UdpIn { host, .. } | Self::UdpOut { host, .. } => host,
        }
    }

    pub fn port(&self) -> u16 {
        match self {
            Self::UdpIn { port, .. } | Self::UdpOut { port, .. } => *port,
        }
    }

    pub fn is_udpin(&self) -> bool {
        matches!(self, Self::UdpIn { .. })
    }

    /// `HOST:PORT` as the resolver wants it (IPv6 hosts in brackets).
    pub fn host_port(&self) -> String {
        let host = self.host();
        if host.contains(':') {
            format!("[{host}]:{}", self.port())
        } else {
            format!("{host}:{}", self.port())
        }
    }
}

impl FromStr for Endpoint {
    type Err = EndpointError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let syntax = || EndpointError::Syntax(s.to_string());
        let (scheme, rest) = s.split_once(':').ok_or_else(syntax)?;
        let (host, port) = rest.rsplit_once(':').ok_or_else(syntax)?;
        // Brackets are only for IPv6 hosts; an unbracketed host with ':' is ambiguous.
        let host = match host.strip_prefix('[') {
            Some(h) => h.strip_suffix(']').ok_or_else(syntax)?,
            None if host.contains(':') => return Err(syntax()),
            None => host,
        };
        if host.is_empty() || host.contains(['[', ']']) || host.contains(char::is_whitespace) {
            return Err(EndpointError::Host(s.to_string()));
        }
        let port: u16 = port
            .parse()
            .map_err(|_| EndpointError::Port(s.to_string(), port.to_string()))?;
        let host = host.to_string();
        match scheme {
            "udpin" => Ok(Self::UdpIn { host, port }),
            "udpout" if port == 0 => Err(EndpointError::ZeroPort(s.to_string())),
            "udpout" => Ok(Self::UdpOut { host, port }),
            other => Err(EndpointError::Scheme(s.to_string(), other.to_string())),
        }
    }
}

impl fmt::Display for Endpoint {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let scheme = if self.is_udpin() { "udpin" } else { "udpout" };
        write!(f, "{scheme}:{}", self.host_port())
    }
}

impl TryFrom<String> for Endpoint {
    type Error = EndpointError;
    fn try_from(s: String) -> Result<Self, Self::Error> {
        s.parse()
    }
}

impl From<Endpoint> for String {
    fn from(e: Endpoint) -> Self {
        e.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_displays() {
        for s in [
            "udpin:0.0.0.0:14550",
            "udpin:127.0.0.1:0",
            "udpout:127.0.0.1:14550",
            "udpout:localhost:14551",
            "udpin:[::1]:14550",
        ] {
            let e: Endpoint = s.parse().unwrap();
            assert_eq!(e.to_string(), s);
        }
        let e: Endpoint = "udpin:[::]:5".parse().unwrap();
        assert_eq!(
            e,
            Endpoint::UdpIn {
                host: "::".into(),
                port: 5
            }
        );
        assert_eq!(e.host_port(), "[::]:5");
    }

    #[test]
    fn rejects_clearly() {
        let err = |s: &str| s.parse::<Endpoint>().unwrap_err();
        assert!(matches!(err("udpin"), EndpointError::Syntax(_)));
        assert!(matches!(err("udpin:14550"), EndpointError::Syntax(_)));
        assert!(matches!(err("udpin::14550"), EndpointError::Host(_)));
        assert!(matches!(err("udpin:1.2.3.4:x"), EndpointError::Port(..)));
        assert!(matches!(
            err("udpin:1.2.3.4:65536"),
            EndpointError::Port(..)
        ));
        assert!(matches!(
            err("udpout:1.2.3.4:0"),
            EndpointError::ZeroPort(_)
        ));
        assert!(matches!(err("tcp:1.2.3.4:5760"), EndpointError::Scheme(..)));
        assert!(matches!(err("udp:1.2.3.4:5760"), EndpointError::Scheme(..)));
        assert!(matches!(err("udpin:::1:5"), EndpointError::Syntax(_)));
        assert!(matches!(err("udpin:[::1:5"), EndpointError::Syntax(_)));
        assert!(err("serial:/dev/ttyS0:57600").to_string().contains("udpin"));
    }

    #[test]
    fn deserializes_from_string() {
        #[derive(Deserialize)]
        struct C {
            link: Endpoint,
        }
        let c: C = serde_json::from_str(r#"{"link":"udpout:127.0.0.1:14550"}"#).unwrap();
        assert_eq!(c.link.port(), 14550);
        assert!(serde_json::from_str::<C>(r#"{"link":"udpout:127.0.0.1"}"#).is_err());
        assert_eq!(
            serde_json::to_string(&c.link).unwrap(),
            r#""udpout:127.0.0.1:14550""#
        );
    }
}
