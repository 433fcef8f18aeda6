//! The Unix-domain-socket baseline transport: `SOCK_SEQPACKET` sockets in the Linux
//! abstract namespace, one or more bincode-serialised messages per packet (the daemon
//! sends what one wake-up produced for a drive as one packet, as it sends one iceoryx2
//! slice; receivers take the messages one by one).
//!
//! The daemon binds one [`Hub`] per drive and stream (`pmtemp/<ns>/drive-<id>/samples`,
//! `…/estimates`): producers connect to the samples hub and send, subscribers connect to
//! the estimates hub and receive. Abstract names need no files (nothing to clean up after
//! a crash, no permissions to get wrong) and vanish with the socket that bound them.
//!
//! Everything is non-blocking, like the iceoryx2 path: a sender whose peer's buffer is
//! full drops the message and counts it (the receiver sees the gap in the sequence
//! numbers) instead of stalling, which is the closest a socket gets to iceoryx2's safe
//! overflow. Send buffers are enlarged to [`SOCKET_BUFFER_BYTES`] (about as many
//! in-flight messages as iceoryx2's sample buffer holds), so the comparison is not
//! decided by a small default queue. Waiting is `ppoll` on the sockets
//! ([`wait_readable`]).

use std::io;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};

use serde::Serialize;
use serde::de::DeserializeOwned;

/// Largest packet: several encoded messages back to back. An `InverterSample` takes about
/// 170 bytes, a `TemperatureEstimate` about 120, so this holds a slice of
/// `qos::ESTIMATE_SLICE_MAX` estimates with room to spare.
pub const MAX_PACKET_BYTES: usize = 2048;

/// Requested `SO_SNDBUF`. The kernel doubles it and caps it at `net.core.wmem_max` (4 MiB
/// by default, which is also what is asked for here); a 170-byte packet costs about 1 KiB
/// of buffer, so this holds several thousand messages.
pub const SOCKET_BUFFER_BYTES: usize = 4 << 20;

/// The stream a socket carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stream {
    Samples,
    Estimates,
}

/// Abstract socket name of one drive's stream in `namespace`.
pub fn socket_name(namespace: &str, drive_id: u32, stream: Stream) -> String {
    let kind = match stream {
        Stream::Samples => "samples",
        Stream::Estimates => "estimates",
    };
    format!("pmtemp/{namespace}/drive-{drive_id}/{kind}")
}

fn last_error() -> io::Error {
    io::Error::last_os_error()
}

fn check(ret: libc::c_int) -> io::Result<libc::c_int> {
    if ret < 0 { Err(last_error()) } else { Ok(ret) }
}

/// `sockaddr_un` for an abstract name (leading NUL, no terminator) and its length.
fn abstract_address(name: &str) -> io::Result<(libc::sockaddr_un, libc::socklen_t)> {
    // SAFETY: sockaddr_un is plain data; all-zero is a valid (empty) address.
    let mut addr: libc::sockaddr_un = unsafe { std::mem::zeroed() };
    addr.sun_family = libc::AF_UNIX as libc::sa_family_t;
    let bytes = name.as_bytes();
    if bytes.len() + 1 > addr.sun_path.len() {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!(
                "socket name `{name}` is {} bytes; abstract names hold at most {} (use a \
                 shorter namespace)",
                bytes.len(),
                addr.sun_path.len() - 1
            ),
        ));
    }
    for (dst, &b) in addr.sun_path[1..].iter_mut().zip(bytes) {
        *dst = b as libc::c_char;
    }
    let len = std::mem::size_of::<libc::sa_family_t>() + 1 + bytes.len();
    Ok((addr, len as libc::socklen_t))
}

fn seqpacket_socket() -> io::Result<OwnedFd> {
    // SAFETY: plain system call; on success we own the returned descriptor.
    let fd = check(unsafe {
        libc::socket(
            libc::AF_UNIX,
            libc::SOCK_SEQPACKET | libc::SOCK_NONBLOCK | libc::SOCK_CLOEXEC,
            0,
        )
    })?;
    // SAFETY: `fd` was just returned by socket() and is owned by nobody else.
    Ok(unsafe { OwnedFd::from_raw_fd(fd) })
}

fn set_send_buffer(fd: RawFd, bytes: usize) {
    let value = bytes.min(i32::MAX as usize) as libc::c_int;
    // SAFETY: `value` outlives the call and its size is passed. A refusal only leaves
    // the default buffer, so the result is ignored.
    unsafe {
        libc::setsockopt(
            fd,
            libc::SOL_SOCKET,
            libc::SO_SNDBUF,
            (&value as *const libc::c_int).cast(),
            std::mem::size_of::<libc::c_int>() as libc::socklen_t,
        );
    }
}

/// What a non-blocking send did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sent {
    Delivered,
    /// The peer's buffer is full: the message was dropped.
    Full,
    /// The peer is gone.
    Closed,
}

/// One connected socket.
#[derive(Debug)]
pub struct Peer {
    fd: OwnedFd,
    buf: Box<[u8; MAX_PACKET_BYTES]>,
    /// The last packet received fills `buf[..filled]`; its messages before `read` were
    /// taken.
    filled: usize,
    read: usize,
    /// Messages that could not be decoded (skipped, with the rest of their packet).
    pub bad_messages: u64,
    /// Who connected (set for peers a [`Hub`] accepted).
    pub info: PeerInfo,
}

/// Identity of an accepted peer: a serial number unique within its hub, and the peer
/// process's pid (`SO_PEERCRED`), so that a receiver can tell producers apart and name
/// them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PeerInfo {
    pub serial: u64,
    pub pid: Option<u32>,
}

/// The pid of the process at the other end of `fd`.
fn peer_pid(fd: RawFd) -> Option<u32> {
    let mut cred = libc::ucred {
        pid: 0,
        uid: 0,
        gid: 0,
    };
    let mut len = std::mem::size_of::<libc::ucred>() as libc::socklen_t;
    // SAFETY: `cred` is a writable ucred of `len` bytes, as SO_PEERCRED expects.
    let rc = unsafe {
        libc::getsockopt(
            fd,
            libc::SOL_SOCKET,
            libc::SO_PEERCRED,
            (&mut cred as *mut libc::ucred).cast(),
            &mut len,
        )
    };
    (rc == 0 && cred.pid > 0).then_some(cred.pid as u32)
}

impl Peer {
    fn from_fd(fd: OwnedFd) -> Self {
        set_send_buffer(fd.as_raw_fd(), SOCKET_BUFFER_BYTES);
        Self {
            fd,
            buf: Box::new([0; MAX_PACKET_BYTES]),
            filled: 0,
            read: 0,
            bad_messages: 0,
            info: PeerInfo::default(),
        }
    }

    /// Connects to the hub bound at `name`. `ECONNREFUSED` means nobody has bound it.
    pub fn connect(name: &str) -> io::Result<Self> {
        let (addr, len) = abstract_address(name)?;
        let fd = seqpacket_socket()?;
        // SAFETY: `addr` is a valid sockaddr_un of `len` bytes.
        let ret = unsafe {
            libc::connect(
                fd.as_raw_fd(),
                (&addr as *const libc::sockaddr_un).cast(),
                len,
            )
        };
        if ret < 0 {
            let e = last_error();
            // A non-blocking SEQPACKET connect to a local listener completes at once or
            // fails; EINPROGRESS is not expected, but would still be a usable socket.
            if e.raw_os_error() != Some(libc::EINPROGRESS) {
                return Err(e);
            }
        }
        Ok(Self::from_fd(fd))
    }

    pub fn raw_fd(&self) -> RawFd {
        self.fd.as_raw_fd()
    }

    /// Encodes and sends one message without blocking.
    pub fn send<T: Serialize>(&mut self, value: &T) -> io::Result<Sent> {
        // Not `buf`: it may still hold received messages nobody has taken yet.
        let mut packet = [0u8; MAX_PACKET_BYTES];
        let n = encode(value, &mut packet)?;
        send_bytes(self.fd.as_raw_fd(), &packet[..n])
    }

    /// Receives one message without blocking: `Ok(None)` when none is pending. A closed
    /// peer is `Err` with `ErrorKind::UnexpectedEof`.
    pub fn receive<T: DeserializeOwned>(&mut self) -> io::Result<Option<T>> {
        loop {
            if self.read < self.filled {
                match decode(&self.buf[self.read..self.filled]) {
                    Some((v, n)) => {
                        self.read += n;
                        return Ok(Some(v));
                    }
                    None => {
                        self.bad_messages += 1;
                        self.read = self.filled;
                    }
                }
            }
            match recv_bytes(self.fd.as_raw_fd(), &mut self.buf[..])? {
                Received::Empty => return Ok(None),
                Received::Closed => {
                    return Err(io::Error::new(
                        io::ErrorKind::UnexpectedEof,
                        "the other side closed the socket",
                    ));
                }
                Received::Message(n) if n <= MAX_PACKET_BYTES => {
                    self.filled = n;
                    self.read = 0;
                }
                Received::Message(_) => self.bad_messages += 1,
            }
        }
    }
}

fn encode<T: Serialize>(value: &T, buf: &mut [u8]) -> io::Result<usize> {
    bincode::serde::encode_into_slice(value, buf, bincode::config::standard())
        .map_err(|e| io::Error::new(io::ErrorKind::InvalidData, format!("bincode: {e}")))
}

/// The first message in `bytes`, and how many bytes it took.
fn decode<T: DeserializeOwned>(bytes: &[u8]) -> Option<(T, usize)> {
    bincode::serde::decode_from_slice(bytes, bincode::config::standard()).ok()
}

fn send_bytes(fd: RawFd, bytes: &[u8]) -> io::Result<Sent> {
    // SAFETY: `bytes` is valid for reading `bytes.len()` bytes. MSG_NOSIGNAL turns a
    // closed peer into EPIPE instead of SIGPIPE.
    let ret = unsafe {
        libc::send(
            fd,
            bytes.as_ptr().cast(),
            bytes.len(),
            libc::MSG_DONTWAIT | libc::MSG_NOSIGNAL,
        )
    };
    if ret >= 0 {
        return Ok(Sent::Delivered);
    }
    let e = last_error();
    match e.raw_os_error() {
        Some(libc::EAGAIN) | Some(libc::ENOBUFS) => Ok(Sent::Full),
        Some(libc::EPIPE) | Some(libc::ECONNRESET) | Some(libc::ENOTCONN) => Ok(Sent::Closed),
        Some(libc::EINTR) => Ok(Sent::Full),
        _ => Err(e),
    }
}

enum Received {
    Message(usize),
    Empty,
    Closed,
}

fn recv_bytes(fd: RawFd, buf: &mut [u8]) -> io::Result<Received> {
    // SAFETY: `buf` is valid for writing `buf.len()` bytes. MSG_TRUNC makes the call
    // return the packet's real length, so an oversized packet is recognised.
    let ret = unsafe {
        libc::recv(
            fd,
            buf.as_mut_ptr().cast(),
            buf.len(),
            libc::MSG_DONTWAIT | libc::MSG_TRUNC,
        )
    };
    if ret > 0 {
        return Ok(Received::Message(ret as usize));
    }
    if ret == 0 {
        // Nothing here sends empty packets, so 0 is the peer's orderly shutdown.
        return Ok(Received::Closed);
    }
    let e = last_error();
    match e.raw_os_error() {
        Some(libc::EAGAIN) | Some(libc::EINTR) => Ok(Received::Empty),
        Some(libc::ECONNRESET) | Some(libc::ENOTCONN) => Ok(Received::Closed),
        _ => Err(e),
    }
}

/// What [`Hub::publish`] did with one message.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Fanout {
    pub delivered: usize,
    /// Peers whose buffer was full (the message was dropped for them).
    pub full: usize,
}

/// A bound socket and the peers that connected to it.
#[derive(Debug)]
pub struct Hub {
    listener: OwnedFd,
    name: String,
    peers: Vec<Peer>,
    next_peer: usize,
    accepted: u64,
    buf: Box<[u8; MAX_PACKET_BYTES]>,
}

impl Hub {
    /// Binds the abstract `name`. `EADDRINUSE` means another process serves it.
    pub fn bind(name: &str) -> io::Result<Self> {
        let (addr, len) = abstract_address(name)?;
        let listener = seqpacket_socket()?;
        // SAFETY: `addr` is a valid sockaddr_un of `len` bytes.
        let bound = unsafe {
            libc::bind(
                listener.as_raw_fd(),
                (&addr as *const libc::sockaddr_un).cast(),
                len,
            )
        };
        if bound < 0 {
            let e = last_error();
            return Err(io::Error::new(
                e.kind(),
                format!(
                    "cannot bind unix socket `@{name}`: {e}{}",
                    if e.raw_os_error() == Some(libc::EADDRINUSE) {
                        " (another daemon serves this drive and namespace)"
                    } else {
                        ""
                    }
                ),
            ));
        }
        // SAFETY: plain system call on our own socket.
        check(unsafe { libc::listen(listener.as_raw_fd(), 16) })?;
        Ok(Self {
            listener,
            name: name.to_string(),
            peers: Vec::new(),
            next_peer: 0,
            accepted: 0,
            buf: Box::new([0; MAX_PACKET_BYTES]),
        })
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    /// Accepts every pending connection; returns how many were added.
    pub fn accept_pending(&mut self) -> io::Result<usize> {
        let mut added = 0;
        loop {
            // SAFETY: plain system call; null address pointers are allowed.
            let fd = unsafe {
                libc::accept4(
                    self.listener.as_raw_fd(),
                    std::ptr::null_mut(),
                    std::ptr::null_mut(),
                    libc::SOCK_NONBLOCK | libc::SOCK_CLOEXEC,
                )
            };
            if fd < 0 {
                let e = last_error();
                return match e.raw_os_error() {
                    Some(libc::EAGAIN) | Some(libc::EINTR) | Some(libc::ECONNABORTED) => Ok(added),
                    _ => Err(e),
                };
            }
            // SAFETY: accept4 returned a new descriptor that nobody else owns.
            let mut peer = Peer::from_fd(unsafe { OwnedFd::from_raw_fd(fd) });
            self.accepted += 1;
            peer.info = PeerInfo {
                serial: self.accepted,
                pid: peer_pid(fd),
            };
            self.peers.push(peer);
            added += 1;
        }
    }

    pub fn peers(&self) -> usize {
        self.peers.len()
    }

    /// The listening socket: readable when a peer is waiting to be accepted.
    pub fn listener_fd(&self) -> RawFd {
        self.listener.as_raw_fd()
    }

    /// The connected peers' sockets: readable when a message (or EOF) is pending.
    pub fn peer_fds(&self) -> impl Iterator<Item = RawFd> + '_ {
        self.peers.iter().map(Peer::raw_fd)
    }

    /// Sends `value` to every peer; peers that closed are dropped.
    pub fn publish<T: Serialize>(&mut self, value: &T) -> io::Result<Fanout> {
        self.publish_all(std::slice::from_ref(value))
    }

    /// Sends `values` to every peer as one packet (they must fit in
    /// [`MAX_PACKET_BYTES`]); a peer whose buffer is full misses all of them.
    pub fn publish_all<T: Serialize>(&mut self, values: &[T]) -> io::Result<Fanout> {
        let mut n = 0;
        for v in values {
            n += encode(v, &mut self.buf[n..])?;
        }
        let bytes = &self.buf[..n];
        let mut out = Fanout::default();
        let mut failed = None;
        self.peers.retain(|p| match send_bytes(p.raw_fd(), bytes) {
            Ok(Sent::Delivered) => {
                out.delivered += 1;
                true
            }
            Ok(Sent::Full) => {
                out.full += 1;
                true
            }
            Ok(Sent::Closed) => false,
            Err(e) => {
                failed = Some(e);
                true
            }
        });
        match failed {
            Some(e) => Err(e),
            None => Ok(out),
        }
    }

    /// The next pending message from any peer (taking peers in turn), or `None`. Peers
    /// that closed are dropped.
    pub fn receive<T: DeserializeOwned>(&mut self) -> io::Result<Option<T>> {
        Ok(self.receive_from()?.map(|(v, _)| v))
    }

    /// [`Self::receive`], with the peer that sent the message.
    pub fn receive_from<T: DeserializeOwned>(&mut self) -> io::Result<Option<(T, PeerInfo)>> {
        let mut tried = 0;
        while tried < self.peers.len() {
            let i = self.next_peer % self.peers.len();
            match self.peers[i].receive() {
                Ok(Some(v)) => return Ok(Some((v, self.peers[i].info))),
                Ok(None) => {
                    self.next_peer = i + 1;
                    tried += 1;
                }
                Err(e) if e.kind() == io::ErrorKind::UnexpectedEof => {
                    self.peers.remove(i);
                }
                Err(e) => return Err(e),
            }
        }
        Ok(None)
    }

    /// Undecodable messages received from all current peers.
    pub fn bad_messages(&self) -> u64 {
        self.peers.iter().map(|p| p.bad_messages).sum()
    }
}

/// Waits until one of `fds` is readable or `timeout_ns` passes; `Ok(true)` when one is.
/// A signal ends the wait early (`Ok(false)`).
pub fn wait_readable(fds: &[RawFd], timeout_ns: u64) -> io::Result<bool> {
    let mut polls: Vec<libc::pollfd> = fds
        .iter()
        .map(|&fd| libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        })
        .collect();
    wait_pollfds(&mut polls, timeout_ns)
}

/// As [`wait_readable`] on a caller-kept array (no allocation per wait).
pub fn wait_pollfds(polls: &mut [libc::pollfd], timeout_ns: u64) -> io::Result<bool> {
    let ts = libc::timespec {
        tv_sec: (timeout_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (timeout_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: `polls` is a valid array of its length, `ts` a valid timespec, and a null
    // signal mask keeps the current one.
    let ret = unsafe {
        libc::ppoll(
            polls.as_mut_ptr(),
            polls.len() as libc::nfds_t,
            &ts,
            std::ptr::null(),
        )
    };
    if ret < 0 {
        let e = last_error();
        if e.raw_os_error() == Some(libc::EINTR) {
            return Ok(false);
        }
        return Err(e);
    }
    Ok(ret > 0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use pmtemp_shared::InverterSample;

    fn unique(tag: &str) -> String {
        format!("pmtemp-uds-test/{tag}/{}", std::process::id())
    }

    #[test]
    fn messages_round_trip_in_order_and_a_second_bind_is_refused() {
        let name = unique("roundtrip");
        let mut hub = Hub::bind(&name).unwrap();
        let e = Hub::bind(&name).unwrap_err();
        assert!(e.to_string().contains("another daemon"), "{e}");
        let mut peer = Peer::connect(&name).unwrap();
        // Data sent before the hub accepts is queued, not lost.
        for k in 0..100u64 {
            let s = InverterSample {
                sequence: k,
                vq_ref_v: k as f64 * 0.5,
                ..Default::default()
            };
            assert_eq!(peer.send(&s).unwrap(), Sent::Delivered);
        }
        assert_eq!(hub.accept_pending().unwrap(), 1);
        for k in 0..100u64 {
            let got: InverterSample = hub.receive().unwrap().expect("a sample");
            assert_eq!(got.sequence, k);
            assert_eq!(got.vq_ref_v, k as f64 * 0.5);
        }
        assert!(hub.receive::<InverterSample>().unwrap().is_none());
    }

    #[test]
    fn publish_fans_out_and_forgets_closed_peers() {
        let name = unique("fanout");
        let mut hub = Hub::bind(&name).unwrap();
        let mut a = Peer::connect(&name).unwrap();
        let b = Peer::connect(&name).unwrap();
        hub.accept_pending().unwrap();
        assert_eq!(hub.peers(), 2);
        let out = hub.publish(&7u64).unwrap();
        assert_eq!(out.delivered, 2);
        assert_eq!(a.receive::<u64>().unwrap(), Some(7));
        drop(b);
        hub.publish(&8u64).unwrap();
        assert_eq!(hub.peers(), 1);
        assert!(matches!(
            a.receive::<u64>().unwrap(),
            Some(8) | None // the drop may be noticed on this or the next send
        ));
    }

    #[test]
    fn a_packet_of_several_messages_is_received_one_by_one() {
        use pmtemp_shared::{TemperatureEstimate, qos};
        let name = unique("packed");
        let mut hub = Hub::bind(&name).unwrap();
        let mut peer = Peer::connect(&name).unwrap();
        hub.accept_pending().unwrap();
        let slice: Vec<TemperatureEstimate> = (0..qos::ESTIMATE_SLICE_MAX as u64)
            .map(|k| TemperatureEstimate {
                sequence: k,
                t_magnet_filtered_c: 20.0 + k as f64,
                uncertainty_c: f64::MAX,
                publish_timestamp_ns: u64::MAX,
                ..Default::default()
            })
            .collect();
        assert_eq!(hub.publish_all(&slice).unwrap().delivered, 1);
        hub.publish(&slice[0]).unwrap();
        for want in slice.iter().chain(&slice[..1]) {
            assert_eq!(
                peer.receive::<TemperatureEstimate>().unwrap().as_ref(),
                Some(want)
            );
        }
        assert!(peer.receive::<TemperatureEstimate>().unwrap().is_none());
        assert_eq!(peer.bad_messages, 0);
    }

    #[test]
    fn a_closed_peer_reads_as_eof_and_wait_times_out() {
        let name = unique("eof");
        let mut hub = Hub::bind(&name).unwrap();
        let mut peer = Peer::connect(&name).unwrap();
        hub.accept_pending().unwrap();
        let t = crate::ipc::now_ns();
        assert!(!wait_readable(&[peer.raw_fd()], 2_000_000).unwrap());
        assert!(crate::ipc::now_ns() - t >= 2_000_000);
        drop(hub);
        let e = peer.receive::<u64>().unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::UnexpectedEof);
        assert!(
            Peer::connect(&name).is_err(),
            "nobody binds the name any more"
        );
    }

    #[test]
    fn a_full_peer_drops_instead_of_blocking() {
        let name = unique("full");
        let mut hub = Hub::bind(&name).unwrap();
        let mut peer = Peer::connect(&name).unwrap();
        hub.accept_pending().unwrap();
        let sample = InverterSample::default();
        let mut full = 0;
        for _ in 0..200_000 {
            if peer.send(&sample).unwrap() == Sent::Full {
                full += 1;
                break;
            }
        }
        assert_eq!(full, 1, "a never-read socket must fill up");
        assert!(hub.receive::<InverterSample>().unwrap().is_some());
    }
}
