//! A minimal HTTP/1.1 client over `std::net::TcpStream` for the `lad serve` tests (loopback
//! only), and a helper that starts the real `lad serve` binary on a free port.
//!
//! Hand-written rather than a client crate: the tests need exactly requests with a few headers,
//! `Content-Length` and chunked bodies, and a Server-Sent Events reader; nothing more.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

/// How long any single read may block before a test fails (a bound, not a synchronisation).
pub const IO_TIMEOUT: Duration = Duration::from_secs(30);

/// A response.
#[derive(Debug)]
pub struct Response {
    /// Status code.
    pub status: u16,
    /// Headers, names lower-cased.
    pub headers: Vec<(String, String)>,
    /// The body, de-chunked.
    pub body: Vec<u8>,
}

impl Response {
    /// The body as JSON (panics with the body if it is not).
    pub fn json(&self) -> Value {
        serde_json::from_slice(&self.body).unwrap_or_else(|e| {
            panic!(
                "status {} body is not JSON ({e}): {}",
                self.status,
                String::from_utf8_lossy(&self.body)
            )
        })
    }

    /// A header's value.
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v.as_str())
    }
}

fn read_head(r: &mut impl BufRead) -> (u16, Vec<(String, String)>) {
    let mut line = String::new();
    r.read_line(&mut line).expect("status line");
    let status = line
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("bad status line {line:?}"));
    let mut headers = Vec::new();
    loop {
        line.clear();
        r.read_line(&mut line).expect("header line");
        let l = line.trim_end();
        if l.is_empty() {
            break;
        }
        if let Some((n, v)) = l.split_once(':') {
            headers.push((n.trim().to_ascii_lowercase(), v.trim().to_string()));
        }
    }
    (status, headers)
}

/// Read one chunk of a chunked body; `None` at the last chunk.
fn read_chunk(r: &mut impl BufRead) -> Option<Vec<u8>> {
    let mut line = String::new();
    r.read_line(&mut line).ok()?;
    let size = usize::from_str_radix(line.trim().split(';').next()?, 16).ok()?;
    if size == 0 {
        return None;
    }
    let mut buf = vec![0; size + 2];
    r.read_exact(&mut buf).ok()?;
    buf.truncate(size);
    Some(buf)
}

/// A client for one server address.
#[derive(Debug, Clone)]
pub struct Client {
    /// The server.
    pub addr: SocketAddr,
    /// Extra headers sent with every request.
    pub headers: Vec<(String, String)>,
}

impl Client {
    /// A client for `addr`.
    pub fn new(addr: SocketAddr) -> Client {
        Client {
            addr,
            headers: Vec::new(),
        }
    }

    fn send(&self, method: &str, path: &str, extra: &[(&str, &str)], body: &[u8]) -> TcpStream {
        let mut s = TcpStream::connect(self.addr).expect("connect to lad serve");
        s.set_read_timeout(Some(IO_TIMEOUT)).expect("timeout");
        let mut req = format!("{method} {path} HTTP/1.1\r\nConnection: close\r\n");
        let mut has_host = false;
        for (n, v) in self
            .headers
            .iter()
            .map(|(n, v)| (n.as_str(), v.as_str()))
            .chain(extra.iter().copied())
        {
            has_host |= n.eq_ignore_ascii_case("host");
            req.push_str(&format!("{n}: {v}\r\n"));
        }
        if !has_host {
            req.push_str(&format!("Host: {}\r\n", self.addr));
        }
        req.push_str(&format!("Content-Length: {}\r\n\r\n", body.len()));
        s.write_all(req.as_bytes()).expect("send request");
        s.write_all(body).expect("send body");
        s
    }

    /// A request with extra headers and a raw body.
    pub fn raw(&self, method: &str, path: &str, extra: &[(&str, &str)], body: &[u8]) -> Response {
        let s = self.send(method, path, extra, body);
        let mut r = BufReader::new(s);
        let (status, headers) = read_head(&mut r);
        let chunked = headers
            .iter()
            .any(|(n, v)| n == "transfer-encoding" && v.contains("chunked"));
        let mut body = Vec::new();
        if chunked {
            while let Some(c) = read_chunk(&mut r) {
                body.extend(c);
            }
        } else if let Some(n) = headers
            .iter()
            .find(|(n, _)| n == "content-length")
            .and_then(|(_, v)| v.parse::<usize>().ok())
        {
            // Some servers (Chromium's DevTools) keep the connection open despite `close`.
            body.resize(n, 0);
            r.read_exact(&mut body).expect("read body");
        } else {
            r.read_to_end(&mut body).expect("read body");
        }
        Response {
            status,
            headers,
            body,
        }
    }

    /// GET.
    pub fn get(&self, path: &str) -> Response {
        self.raw("GET", path, &[], b"")
    }

    /// POST a JSON value.
    pub fn post(&self, path: &str, body: &Value) -> Response {
        self.raw(
            "POST",
            path,
            &[("Content-Type", "application/json")],
            body.to_string().as_bytes(),
        )
    }

    /// Open a Server-Sent Events stream.
    pub fn events(&self, path: &str) -> Events {
        let s = self.send("GET", path, &[("Accept", "text/event-stream")], b"");
        let mut r = BufReader::new(s);
        let (status, headers) = read_head(&mut r);
        assert_eq!(status, 200, "SSE {path}: {headers:?}");
        let chunked = headers
            .iter()
            .any(|(n, v)| n == "transfer-encoding" && v.contains("chunked"));
        Events {
            r,
            chunked,
            buf: String::new(),
        }
    }
}

/// A Server-Sent Events stream.
#[derive(Debug)]
pub struct Events {
    r: BufReader<TcpStream>,
    chunked: bool,
    buf: String,
}

impl Events {
    /// The next event as (name, JSON data); `None` when the stream ends. Comments (keep-alive)
    /// are skipped.
    pub fn next_event(&mut self) -> Option<(String, Value)> {
        loop {
            if let Some(end) = self.buf.find("\n\n") {
                let block: String = self.buf.drain(..end + 2).collect();
                let mut name = String::from("message");
                let mut data = String::new();
                for line in block.lines() {
                    if let Some(v) = line.strip_prefix("event:") {
                        name = v.trim().to_string();
                    } else if let Some(v) = line.strip_prefix("data:") {
                        data.push_str(v.strip_prefix(' ').unwrap_or(v));
                    }
                }
                if data.is_empty() {
                    continue;
                }
                let v = serde_json::from_str(&data).unwrap_or(Value::String(data));
                return Some((name, v));
            }
            let more = if self.chunked {
                read_chunk(&mut self.r)?
            } else {
                let mut b = vec![0; 4096];
                let n = self.r.read(&mut b).ok()?;
                if n == 0 {
                    return None;
                }
                b.truncate(n);
                b
            };
            self.buf.push_str(&String::from_utf8_lossy(&more));
        }
    }
}

/// Poll `f` until it returns `Some`, failing the test after `limit` (a bounded wait on a
/// condition, never a guessed sleep).
#[track_caller]
pub fn poll<T>(what: &str, limit: Duration, mut f: impl FnMut() -> Option<T>) -> T {
    let start = Instant::now();
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(start.elapsed() < limit, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// A `lad serve` process on 127.0.0.1 with a free port; killed when dropped.
#[derive(Debug)]
pub struct Serve {
    child: Child,
    /// The address it printed on its first line.
    pub addr: SocketAddr,
    /// Its data directory.
    pub data: PathBuf,
}

impl Serve {
    /// Start `lad serve --listen 127.0.0.1:0 --data DATA` plus `args`.
    pub fn start(data: &Path, args: &[&str]) -> Serve {
        let mut child = Command::new(crate::bin("lad"))
            .args(["serve", "--listen", "127.0.0.1:0", "--data"])
            .arg(data)
            .args(args)
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .spawn()
            .expect("lad serve starts");
        let mut line = String::new();
        BufReader::new(child.stdout.take().expect("stdout"))
            .read_line(&mut line)
            .expect("first line");
        let addr = line
            .trim_end()
            .strip_prefix("listening on http://")
            .and_then(|a| a.parse().ok())
            .unwrap_or_else(|| panic!("first line was {line:?}"));
        Serve {
            child,
            addr,
            data: data.to_path_buf(),
        }
    }

    /// A client for it.
    pub fn client(&self) -> Client {
        Client::new(self.addr)
    }

    /// The process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Send a signal (`"TERM"`, `"INT"`) and wait, at most `limit`, for the exit status.
    pub fn signal_and_wait(&mut self, sig: &str, limit: Duration) -> std::process::ExitStatus {
        let ok = Command::new("kill")
            .args([&format!("-{sig}"), &self.pid().to_string()])
            .status()
            .expect("kill")
            .success();
        assert!(ok, "kill -{sig} failed");
        poll("lad serve to exit", limit, || {
            self.child.try_wait().expect("wait")
        })
    }
}

impl Drop for Serve {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
