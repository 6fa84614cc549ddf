//! A MAVLink UDP link over a tokio socket.
//!
//! Unlike the `mavlink` crate's `udpin`, which keeps only the last sender as its peer, a `udpin`
//! link here remembers up to [`MAX_PEERS`] senders (most recent first) and sends every frame to all
//! of them, so a second ground station or test script doesn't steal the first one's replies. Before
//! anyone has been heard from, sends are dropped and counted, not errors.
use std::io;
use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, MutexGuard};

use tokio::net::UdpSocket;

use super::endpoint::Endpoint;

/// How many `udpin` peers are remembered; the least recently heard is forgotten first.
pub const MAX_PEERS: usize = 8;

/// A receive buffer that holds any UDP datagram (several frames may share one).
pub const RECV_BUFFER_LEN: usize = 65_536;

/// A snapshot of a link's counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkCounters {
    /// Datagrams received.
    pub received: u64,
    /// Datagrams sent (one per peer reached).
    pub sent: u64,
    /// Frames dropped because a `udpin` link had no peer yet.
    pub dropped_no_peer: u64,
    /// Failed `send_to` calls.
    pub send_errors: u64,
    /// Transient receive errors skipped (ICMP "port unreachable" echoed back by some stacks).
    pub recv_errors: u64,
    /// Peers forgotten because the peer list was full.
    pub peers_evicted: u64,
}

#[derive(Default)]
struct Counters {
    received: AtomicU64,
    sent: AtomicU64,
    dropped_no_peer: AtomicU64,
    send_errors: AtomicU64,
    recv_errors: AtomicU64,
    peers_evicted: AtomicU64,
}

fn bump(c: &AtomicU64) {
    c.fetch_add(1, Ordering::Relaxed);
}

/// Fixed-capacity peer list, most recently heard first.
#[derive(Debug, Clone, Copy)]
struct Peers {
    addrs: [SocketAddr; MAX_PEERS],
    len: usize,
}

impl Peers {
    fn new() -> Self {
        Self {
            addrs: [SocketAddr::from(([0, 0, 0, 0], 0)); MAX_PEERS],
            len: 0,
        }
    }

    /// Moves `addr` to the front, inserting it if new. Returns true if a peer was evicted.
    fn touch(&mut self, addr: SocketAddr) -> bool {
        if self.len > 0 && self.addrs[0] == addr {
            return false; // the common case: the same peer again
        }
        let (end, evicted) = match self.as_slice().iter().position(|a| *a == addr) {
            Some(i) => (i, false),
            None if self.len < MAX_PEERS => {
                self.len += 1;
                (self.len - 1, false)
            }
            None => (MAX_PEERS - 1, true),
        };
        self.addrs.copy_within(0..end, 1);
        self.addrs[0] = addr;
        evicted
    }

    fn as_slice(&self) -> &[SocketAddr] {
        &self.addrs[..self.len]
    }
}

pub struct UdpLink {
    socket: UdpSocket,
    endpoint: Endpoint,
    /// `udpout`: where every frame goes. `None` for `udpin`.
    target: Option<SocketAddr>,
    peers: Mutex<Peers>,
    counters: Counters,
}

impl UdpLink {
    pub async fn open(endpoint: &Endpoint) -> io::Result<Self> {
        let addr = resolve(endpoint).await?;
        let (socket, target) = match endpoint {
            Endpoint::UdpIn { .. } => (UdpSocket::bind(addr).await?, None),
            Endpoint::UdpOut { .. } => {
                let socket = UdpSocket::bind((local_interface(addr), 0)).await?;
                // Lets `udpout:192.168.1.255:14550` work; harmless otherwise.
                socket.set_broadcast(true)?;
                (socket, Some(addr))
            }
        };
        // Not `connect`ed: a connected socket turns ICMP "port unreachable" into recv errors
        // while the other side is not up yet, and would ignore replies from other addresses.
        Ok(Self {
            socket,
            endpoint: endpoint.clone(),
            target,
            peers: Mutex::new(Peers::new()),
            counters: Counters::default(),
        })
    }

    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    pub fn endpoint(&self) -> &Endpoint {
        &self.endpoint
    }

    /// The `udpout` destination; `None` for `udpin`.
    pub fn target(&self) -> Option<SocketAddr> {
        self.target
    }

    /// Known `udpin` peers, most recently heard first.
    pub fn peers(&self) -> Vec<SocketAddr> {
        self.lock_peers().as_slice().to_vec()
    }

    pub fn counters(&self) -> LinkCounters {
        let c = &self.counters;
        let get = |a: &AtomicU64| a.load(Ordering::Relaxed);
        LinkCounters {
            received: get(&c.received),
            sent: get(&c.sent),
            dropped_no_peer: get(&c.dropped_no_peer),
            send_errors: get(&c.send_errors),
            recv_errors: get(&c.recv_errors),
            peers_evicted: get(&c.peers_evicted),
        }
    }

    /// Receives one datagram. On `udpin` the sender becomes (or stays) a peer. A datagram
    /// longer than `buf` is cut short by the OS: use a buffer of [`RECV_BUFFER_LEN`].
    pub async fn recv(&self, buf: &mut [u8]) -> io::Result<(usize, SocketAddr)> {
        loop {
            match self.socket.recv_from(buf).await {
                Ok((n, from)) => {
                    bump(&self.counters.received);
                    if self.target.is_none() && self.lock_peers().touch(from) {
                        bump(&self.counters.peers_evicted);
                    }
                    return Ok((n, from));
                }
                Err(e) if is_transient(&e) => bump(&self.counters.recv_errors),
                Err(e) => return Err(e),
            }
        }
    }

    /// Sends one datagram: `udpout` to its target, `udpin` to every known peer. Returns how
    /// many peers it reached; 0 (and counted) if a `udpin` link has not heard from anyone yet.
    /// Fails only if every attempt failed.
    pub async fn send(&self, frame: &[u8]) -> io::Result<usize> {
        if let Some(target) = self.target {
            return self.send_to(frame, target).await.map(|()| 1);
        }
        // Copy the list out: the lock must not be held across an await.
        let peers = *self.lock_peers();
        if peers.len == 0 {
            bump(&self.counters.dropped_no_peer);
            return Ok(0);
        }
        let mut reached = 0;
        let mut last_err = None;
        for &peer in peers.as_slice() {
            match self.send_to(frame, peer).await {
                Ok(()) => reached += 1,
                Err(e) => last_err = Some(e),
            }
        }
        match last_err {
            Some(e) if reached == 0 => Err(e),
            _ => Ok(reached),
        }
    }

    /// Sends one datagram to one address (e.g. a COMMAND_ACK to whoever asked).
    pub async fn send_to(&self, frame: &[u8], to: SocketAddr) -> io::Result<()> {
        match self.socket.send_to(frame, to).await {
            Ok(_) => {
                bump(&self.counters.sent);
                Ok(())
            }
            Err(e) => {
                bump(&self.counters.send_errors);
                Err(e)
            }
        }
    }

    fn lock_peers(&self) -> MutexGuard<'_, Peers> {
        // The list is always consistent (plain copies), so a poisoned lock is still usable.
        self.peers.lock().unwrap_or_else(|e| e.into_inner())
    }
}

impl std::fmt::Debug for UdpLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("UdpLink")
            .field("endpoint", &self.endpoint.to_string())
            .field("local", &self.socket.local_addr().ok())
            .field("target", &self.target)
            .field("peers", &self.lock_peers().as_slice())
            .finish()
    }
}

/// First address for the endpoint's host, preferring IPv4 (`localhost` may list `::1` first
/// while ground stations listen on IPv4).
async fn resolve(endpoint: &Endpoint) -> io::Result<SocketAddr> {
    let mut first = None;
    for addr in tokio::net::lookup_host(endpoint.host_port()).await? {
        if addr.is_ipv4() {
            return Ok(addr);
        }
        first.get_or_insert(addr);
    }
    first.ok_or_else(|| {
        io::Error::new(
            io::ErrorKind::NotFound,
            format!("{endpoint}: host has no address"),
        )
    })
}

/// The address of the interface that reaches `target`, so that a `udpout` link listens there
/// only (loopback for loopback), not on every interface. Broadcast targets, or a target no route
/// reaches, fall back to every interface.
fn local_interface(target: SocketAddr) -> IpAddr {
    let any: IpAddr = if target.is_ipv4() {
        Ipv4Addr::UNSPECIFIED.into()
    } else {
        Ipv6Addr::UNSPECIFIED.into()
    };
    if target.ip().is_loopback() {
        return target.ip();
    }
    // A UDP connect sends nothing: it only asks the routing table which interface it would use.
    let routed = std::net::UdpSocket::bind((any, 0))
        .and_then(|s| s.connect(target).and_then(|()| s.local_addr()));
    match routed {
        Ok(a) if !a.ip().is_unspecified() => a.ip(),
        _ => any,
    }
}

fn is_transient(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::ConnectionRefused | io::ErrorKind::ConnectionReset
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;
    use tokio::time::timeout;

    fn addr(port: u16) -> SocketAddr {
        SocketAddr::from(([127, 0, 0, 1], port))
    }

    #[test]
    fn peers_most_recent_first_and_bounded() {
        let mut p = Peers::new();
        assert!(!p.touch(addr(1)));
        assert!(!p.touch(addr(2)));
        assert_eq!(p.as_slice(), &[addr(2), addr(1)]);
        assert!(!p.touch(addr(1)));
        assert_eq!(p.as_slice(), &[addr(1), addr(2)]);
        assert!(!p.touch(addr(1)));
        assert_eq!(p.len, 2);
        for i in 3..=MAX_PEERS as u16 {
            assert!(!p.touch(addr(i)));
        }
        assert_eq!(p.len, MAX_PEERS);
        // Full: the least recently heard (2) goes.
        assert!(p.touch(addr(100)));
        assert_eq!(p.len, MAX_PEERS);
        assert_eq!(p.as_slice()[0], addr(100));
        assert!(!p.as_slice().contains(&addr(2)));
        assert!(p.as_slice().contains(&addr(1)));
        // Re-touching an existing one in a full list evicts nothing.
        assert!(!p.touch(addr(1)));
        assert_eq!(p.as_slice()[0], addr(1));
        assert_eq!(p.len, MAX_PEERS);
    }

    /// The daemon shares a link between tasks: its futures must be `Send`.
    #[allow(dead_code)]
    fn futures_are_send(link: &UdpLink, buf: &mut [u8]) {
        fn is_send<T: Send>(_: T) {}
        is_send(link.send(b""));
        is_send(link.recv(buf));
        is_send(UdpLink::open(link.endpoint()));
    }

    #[tokio::test]
    async fn udpout_listens_on_the_interface_it_sends_to() {
        let link = UdpLink::open(&"udpout:127.0.0.1:9".parse().unwrap())
            .await
            .unwrap();
        assert_eq!(
            link.local_addr().unwrap().ip(),
            IpAddr::from([127, 0, 0, 1])
        );
        assert!(local_interface(addr(9)).is_loopback());
    }

    #[tokio::test]
    async fn udpin_drops_until_it_hears_a_peer() {
        let t = Duration::from_secs(5);
        let server = UdpLink::open(&"udpin:127.0.0.1:0".parse().unwrap())
            .await
            .unwrap();
        assert_eq!(server.send(b"x").await.unwrap(), 0);
        assert_eq!(server.counters().dropped_no_peer, 1);

        let port = server.local_addr().unwrap().port();
        let client = UdpLink::open(&format!("udpout:127.0.0.1:{port}").parse().unwrap())
            .await
            .unwrap();
        assert_eq!(client.send(b"hello").await.unwrap(), 1);
        let mut buf = [0u8; 64];
        let (n, from) = timeout(t, server.recv(&mut buf)).await.unwrap().unwrap();
        assert_eq!(&buf[..n], b"hello");
        assert_eq!(server.peers(), vec![from]);
        assert_eq!(server.send(b"back").await.unwrap(), 1);
        let (n, _) = timeout(t, client.recv(&mut buf)).await.unwrap().unwrap();
        assert_eq!(&buf[..n], b"back");
        assert_eq!(client.counters().sent, 1);
        assert_eq!(client.counters().received, 1);
    }
}
