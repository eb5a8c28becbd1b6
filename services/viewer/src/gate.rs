//! The live view's front door: one TCP port that takes the Foxglove SDK's subprotocol
//! (`foxglove.sdk.v1`, `foxglove.sdk.v1.1`) and the older `foxglove.websocket.v1` (the
//! `@foxglove/ws-protocol` client, older Lichtblick releases), which is the same protocol
//! under another name. The SDK's server, which knows only its own names, listens on a
//! loopback port behind it; the gate reads each client's upgrade request, renames an older
//! subprotocol to the SDK's on the way in and back in the server's answer, then passes the
//! bytes through untouched both ways.
//!
//! The handshake's rewriting is pure ([`rewrite_request`], [`rewrite_response`]); the rest
//! is threads and sockets.

use std::io::{Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

/// The SDK's first subprotocol, what an older client is given.
pub const SDK: &str = "foxglove.sdk.v1";
/// The older protocol's name.
pub const LEGACY: &str = "foxglove.websocket.v1";
/// The longest upgrade request or answer read (a client that sends more is refused).
const MAX_HEAD: usize = 16 * 1024;
/// How long a client may take to send its upgrade request.
const HEAD_TIMEOUT: Duration = Duration::from_secs(5);

/// What the gate did with a request.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Rewrite {
    /// Passed on as it came (it offers one of the SDK's names, or none: the server answers).
    AsIs,
    /// It offered only the older name: passed on asking for the SDK's; the answer is to be
    /// renamed back.
    Legacy(String),
}

/// The subprotocols a request head offers (every `Sec-WebSocket-Protocol` line, comma-split).
fn offered(head: &str) -> Vec<&str> {
    head.split("\r\n")
        .filter_map(|l| l.split_once(':'))
        .filter(|(k, _)| k.trim().eq_ignore_ascii_case("sec-websocket-protocol"))
        .flat_map(|(_, v)| v.split(','))
        .map(str::trim)
        .filter(|p| !p.is_empty())
        .collect()
}

/// Replaces the value of every `Sec-WebSocket-Protocol` line of `head` by `value`.
fn with_protocol(head: &str, value: &str) -> String {
    head.split("\r\n")
        .map(|l| match l.split_once(':') {
            Some((k, _)) if k.trim().eq_ignore_ascii_case("sec-websocket-protocol") => {
                format!("{}: {value}", k.trim())
            }
            _ => l.to_string(),
        })
        .collect::<Vec<_>>()
        .join("\r\n")
}

/// The request head to pass to the SDK's server, and what was done.
pub fn rewrite_request(head: &str) -> (String, Rewrite) {
    let offers = offered(head);
    if offers.iter().any(|p| p.starts_with("foxglove.sdk.")) {
        return (head.to_string(), Rewrite::AsIs);
    }
    match offers.iter().find(|p| **p == LEGACY) {
        Some(p) => (with_protocol(head, SDK), Rewrite::Legacy(p.to_string())),
        None => (head.to_string(), Rewrite::AsIs),
    }
}

/// The server's answer head to give the client.
pub fn rewrite_response(head: &str, rewrite: &Rewrite) -> String {
    match rewrite {
        Rewrite::AsIs => head.to_string(),
        Rewrite::Legacy(name) if offered(head).contains(&SDK) => with_protocol(head, name),
        Rewrite::Legacy(_) => head.to_string(),
    }
}

/// Reads up to the end of an HTTP head (`\r\n\r\n`): the head, and what came after it.
fn read_head(s: &mut TcpStream) -> std::io::Result<(String, Vec<u8>)> {
    let mut buf = Vec::with_capacity(1024);
    let mut chunk = [0u8; 1024];
    loop {
        if let Some(end) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            let rest = buf.split_off(end + 4);
            let head = String::from_utf8_lossy(&buf[..end]).into_owned();
            return Ok((head, rest));
        }
        if buf.len() > MAX_HEAD {
            return Err(std::io::Error::other("an HTTP head longer than 16 KiB"));
        }
        let n = s.read(&mut chunk)?;
        if n == 0 {
            return Err(std::io::Error::new(
                std::io::ErrorKind::UnexpectedEof,
                "the connection ended inside its HTTP head",
            ));
        }
        buf.extend_from_slice(&chunk[..n]);
    }
}

/// The gate's counters.
#[derive(Debug, Default)]
pub struct GateCounts {
    /// Connections passed through as they came.
    pub sdk: AtomicU64,
    /// Connections of the older subprotocol, renamed.
    pub legacy: AtomicU64,
    /// Connections refused or broken before their handshake ended.
    pub failed: AtomicU64,
}

/// A running gate.
pub struct Gate {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    counts: Arc<GateCounts>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Gate {
    /// Listens on `host:port` (0: any free port) and passes each client to `backend`.
    pub fn start(host: &str, port: u16, backend: SocketAddr) -> std::io::Result<Self> {
        let listener = TcpListener::bind((host, port))?;
        let addr = listener.local_addr()?;
        listener.set_nonblocking(true)?;
        let stop = Arc::new(AtomicBool::new(false));
        let counts = Arc::new(GateCounts::default());
        let thread = {
            let (stop, counts) = (stop.clone(), counts.clone());
            std::thread::Builder::new()
                .name("view-gate".into())
                .spawn(move || {
                    while !stop.load(Ordering::Relaxed) {
                        match listener.accept() {
                            Ok((client, _)) => {
                                let counts = counts.clone();
                                let _ = std::thread::Builder::new()
                                    .name("view-client".into())
                                    .spawn(move || {
                                        if let Err(e) = serve(client, backend, &counts) {
                                            counts.failed.fetch_add(1, Ordering::Relaxed);
                                            tracing::warn!("a live-view client: {e}");
                                        }
                                    });
                            }
                            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                                std::thread::sleep(Duration::from_millis(20));
                            }
                            Err(e) => {
                                tracing::warn!("the live view's port: {e}");
                                std::thread::sleep(Duration::from_millis(100));
                            }
                        }
                    }
                })?
        };
        Ok(Self {
            addr,
            stop,
            counts,
            thread: Some(thread),
        })
    }

    /// Where clients connect.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The connections so far.
    pub fn counts(&self) -> &GateCounts {
        &self.counts
    }
}

impl Drop for Gate {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// One client: its handshake, rewritten where it must be, then bytes both ways until
/// either side ends.
fn serve(mut client: TcpStream, backend: SocketAddr, counts: &GateCounts) -> std::io::Result<()> {
    client.set_nodelay(true)?;
    client.set_read_timeout(Some(HEAD_TIMEOUT))?;
    let (head, early) = read_head(&mut client)?;
    let (request, rewrite) = rewrite_request(&head);
    let mut server = TcpStream::connect_timeout(&backend, HEAD_TIMEOUT)?;
    server.set_nodelay(true)?;
    server.set_read_timeout(Some(HEAD_TIMEOUT))?;
    server.write_all(request.as_bytes())?;
    server.write_all(b"\r\n\r\n")?;
    server.write_all(&early)?;
    let (answer, after) = read_head(&mut server)?;
    client.write_all(rewrite_response(&answer, &rewrite).as_bytes())?;
    client.write_all(b"\r\n\r\n")?;
    client.write_all(&after)?;
    match rewrite {
        Rewrite::AsIs => counts.sdk.fetch_add(1, Ordering::Relaxed),
        Rewrite::Legacy(_) => counts.legacy.fetch_add(1, Ordering::Relaxed),
    };
    client.set_read_timeout(None)?;
    server.set_read_timeout(None)?;
    let (mut c2, mut s2) = (client.try_clone()?, server.try_clone()?);
    let up = std::thread::Builder::new()
        .name("view-up".into())
        .spawn(move || {
            let _ = std::io::copy(&mut c2, &mut s2);
            let _ = s2.shutdown(Shutdown::Write);
        })?;
    let _ = std::io::copy(&mut server, &mut client);
    let _ = client.shutdown(Shutdown::Both);
    let _ = server.shutdown(Shutdown::Both);
    let _ = up.join();
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const REQ: &str = "GET / HTTP/1.1\r\nHost: 127.0.0.1:8765\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13";

    #[test]
    fn an_older_client_is_renamed_on_the_way_in_and_back() {
        let req = format!("{REQ}\r\nsec-websocket-protocol: {LEGACY}");
        let (out, rw) = rewrite_request(&req);
        assert_eq!(rw, Rewrite::Legacy(LEGACY.into()));
        assert!(
            out.ends_with(&format!("sec-websocket-protocol: {SDK}")),
            "{out}"
        );
        assert!(out.starts_with(REQ), "nothing else changes: {out}");
        let answer = format!(
            "HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\nSec-WebSocket-Protocol: {SDK}"
        );
        let back = rewrite_response(&answer, &rw);
        assert!(
            back.ends_with(&format!("Sec-WebSocket-Protocol: {LEGACY}")),
            "{back}"
        );
        assert!(back.starts_with("HTTP/1.1 101"), "{back}");
    }

    #[test]
    fn sdk_clients_and_strangers_pass_as_they_came() {
        for offer in [
            format!("Sec-WebSocket-Protocol: {SDK}"),
            format!("Sec-WebSocket-Protocol: {LEGACY}, foxglove.sdk.v1.1"),
            "Sec-WebSocket-Protocol: chat".to_string(),
            String::new(),
        ] {
            let req = format!("{REQ}\r\n{offer}");
            let (out, rw) = rewrite_request(&req);
            assert_eq!(
                (out.as_str(), &rw),
                (req.as_str(), &Rewrite::AsIs),
                "{offer}"
            );
            let answer = "HTTP/1.1 400 Bad Request";
            assert_eq!(rewrite_response(answer, &rw), answer);
        }
        // a refusal of a renamed client is passed on as it is
        let rw = Rewrite::Legacy(LEGACY.into());
        assert_eq!(
            rewrite_response("HTTP/1.1 400 Bad Request", &rw),
            "HTTP/1.1 400 Bad Request"
        );
    }

    #[test]
    fn offers_across_lines_and_commas_are_all_seen() {
        let req =
            format!("{REQ}\r\nSec-WebSocket-Protocol: a, b\r\nSEC-WEBSOCKET-PROTOCOL:  {LEGACY} ");
        assert_eq!(offered(&req), vec!["a", "b", LEGACY]);
        assert!(matches!(rewrite_request(&req).1, Rewrite::Legacy(_)));
    }

    #[test]
    fn a_head_is_read_to_its_end_and_what_follows_is_kept() {
        let l = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = l.local_addr().unwrap();
        let t = std::thread::spawn(move || {
            let mut s = TcpStream::connect(addr).unwrap();
            s.write_all(b"GET / HTTP/1.1\r\nA: b\r\n\r\nfirst frame")
                .unwrap();
        });
        let (mut s, _) = l.accept().unwrap();
        t.join().unwrap();
        let (head, rest) = read_head(&mut s).unwrap();
        assert_eq!(head, "GET / HTTP/1.1\r\nA: b");
        assert_eq!(rest, b"first frame");
        // a connection that ends inside its head is an error, not a hang
        let t = std::thread::spawn(move || {
            let mut s = TcpStream::connect(addr).unwrap();
            s.write_all(b"GET / HT").unwrap();
        });
        let (mut s, _) = l.accept().unwrap();
        t.join().unwrap();
        assert!(read_head(&mut s).is_err());
    }
}
