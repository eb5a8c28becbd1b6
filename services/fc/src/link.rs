//! The SITL process and its MSP/CLI port (TCP, UART1).

use std::io::{Read, Write};
use std::net::TcpStream;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};

/// The firmware process, killed with this one (PR_SET_PDEATHSIG) and on drop.
pub struct Sitl {
    child: Child,
    /// Its log (stdout and stderr).
    pub log: PathBuf,
}

impl Sitl {
    /// Starts `binary` in `workdir` (its `eeprom.bin`, the saved configuration, lives there).
    pub fn start(binary: &Path, workdir: &Path) -> anyhow::Result<Self> {
        std::fs::create_dir_all(workdir)
            .with_context(|| format!("creating the firmware's directory {}", workdir.display()))?;
        let log = workdir.join("sitl.log");
        let out = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log)
            .with_context(|| format!("opening {}", log.display()))?;
        // absolute: the child resolves a relative path from its own directory
        let binary = binary.canonicalize().with_context(|| {
            format!(
                "the Betaflight SITL {} (build it with deploy/betaflight.sh)",
                binary.display()
            )
        })?;
        let mut cmd = Command::new(&binary);
        cmd.current_dir(workdir)
            .stdin(Stdio::null())
            .stdout(out.try_clone()?)
            .stderr(out);
        // the firmware's stdout is a file, block-buffered: a kill would lose its last lines.
        // coreutils' stdbuf library makes it line-buffered, when it is installed.
        const STDBUF: &str = "/usr/libexec/coreutils/libstdbuf.so";
        if Path::new(STDBUF).exists() {
            cmd.env("LD_PRELOAD", STDBUF).env("_STDBUF_O", "L");
        }
        // SAFETY: prctl and close_range/fcntl are async-signal-safe; nothing else runs
        // between fork and exec
        unsafe {
            cmd.pre_exec(|| {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                // the firmware inherits its stdio, none of this process's iceoryx2 files
                dualcam_runtime::child::cloexec_inherited();
                Ok(())
            });
        }
        let child = cmd.spawn().with_context(|| {
            format!(
                "starting the Betaflight SITL {} (build it with deploy/betaflight.sh)",
                binary.display()
            )
        })?;
        Ok(Self { child, log })
    }

    /// The process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// The exit status once it has exited.
    pub fn exited(&mut self) -> Option<std::process::ExitStatus> {
        self.child.try_wait().ok().flatten()
    }

    /// Waits up to `timeout` for it to exit (after `save`, which reboots: exits).
    pub fn wait_exit(&mut self, timeout: Duration) -> bool {
        let end = Instant::now() + timeout;
        while Instant::now() < end {
            if self.exited().is_some() {
                return true;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        false
    }
}

impl Drop for Sitl {
    fn drop(&mut self) {
        if self.exited().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// The MSP/CLI port.
pub struct Port {
    stream: TcpStream,
    buf: Vec<u8>,
    port: u16,
}

impl Port {
    /// Connects to 127.0.0.1:`port`, retrying until `timeout` (the SITL opens it a moment
    /// after it starts).
    pub fn connect(port: u16, timeout: Duration) -> anyhow::Result<Self> {
        let end = Instant::now() + timeout;
        loop {
            match TcpStream::connect(("127.0.0.1", port)) {
                Ok(stream) => {
                    stream.set_nodelay(true)?;
                    return Ok(Self {
                        stream,
                        buf: Vec::new(),
                        port,
                    });
                }
                Err(e) if Instant::now() >= end => {
                    bail!("the firmware's MSP port 127.0.0.1:{port} did not answer: {e}")
                }
                Err(_) => std::thread::sleep(Duration::from_millis(50)),
            }
        }
    }

    fn read_some(&mut self, until: Instant) -> anyhow::Result<()> {
        let left = until.saturating_duration_since(Instant::now());
        if left.is_zero() {
            bail!("timed out");
        }
        self.stream.set_read_timeout(Some(left))?;
        let mut chunk = [0u8; 4096];
        match self.stream.read(&mut chunk) {
            Ok(0) => bail!("the firmware closed its MSP port"),
            Ok(n) => {
                self.buf.extend_from_slice(&chunk[..n]);
                Ok(())
            }
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                bail!("timed out")
            }
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => Ok(()),
            Err(e) => Err(e.into()),
        }
    }

    /// One MSP v1 request and its reply's payload, within `timeout`.
    pub fn request(
        &mut self,
        cmd: u16,
        payload: &[u8],
        timeout: Duration,
    ) -> anyhow::Result<Vec<u8>> {
        let mut out = Vec::with_capacity(8 + payload.len());
        dualcam_msp::encode_v1(cmd as u8, payload, &mut out);
        self.stream.write_all(&out)?;
        let until = Instant::now() + timeout;
        loop {
            // skip anything before a reply's preamble (a late reply, CLI text)
            while !self.buf.is_empty() && !self.buf.starts_with(b"$") {
                self.buf.remove(0);
            }
            match dualcam_msp::decode_reply(&self.buf) {
                Ok((c, p, n)) => {
                    self.buf.drain(..n);
                    if c == cmd {
                        return Ok(p);
                    }
                }
                Err(dualcam_msp::DecodeError::Truncated) => {
                    self.read_some(until)
                        .with_context(|| format!("MSP command {cmd}: no reply"))?;
                }
                Err(dualcam_msp::DecodeError::Refused(c)) => {
                    self.buf.drain(..6.min(self.buf.len()));
                    if c == cmd {
                        bail!("the firmware refused MSP command {cmd}");
                    }
                }
                Err(_) => {
                    self.buf.remove(0);
                }
            }
        }
    }

    /// Sends `text` and reads until the CLI's prompt; returns what came before it.
    fn cli_exchange(&mut self, text: &[u8], timeout: Duration) -> anyhow::Result<String> {
        self.buf.clear();
        self.stream.write_all(text)?;
        let until = Instant::now() + timeout;
        loop {
            if let Some(at) = find(&self.buf, b"\r\n# ") {
                let s = String::from_utf8_lossy(&self.buf[..at]).into_owned();
                self.buf.drain(..at + 4);
                return Ok(s);
            }
            self.read_some(until)?;
        }
    }

    /// Waits until the firmware answers MSP (its serial task runs: the TCP port is open a
    /// while before that, and bytes sent then are lost), retrying until `timeout`; returns
    /// the MSP_API_VERSION reply.
    /// A connection made as the SITL starts is sometimes never served (its log shows no "New
    /// connection"): after 3 s without an answer the port is connected again.
    pub fn wait_answering(&mut self, timeout: Duration) -> anyhow::Result<Vec<u8>> {
        let end = Instant::now() + timeout;
        let mut since = Instant::now();
        loop {
            match self.request(
                dualcam_msp::MSP_API_VERSION,
                &[],
                Duration::from_millis(250),
            ) {
                Ok(p) => return Ok(p),
                Err(e) if Instant::now() >= end => {
                    return Err(e.context(format!(
                        "the firmware did not answer MSP within {timeout:?}"
                    )));
                }
                Err(_) if since.elapsed() > Duration::from_secs(3) => {
                    let left = end.saturating_duration_since(Instant::now());
                    *self = Self::connect(self.port, left.max(Duration::from_millis(100)))?;
                    since = Instant::now();
                }
                Err(_) => {}
            }
        }
    }

    /// Enters the CLI (`#`), once the firmware answers MSP. One `#` only: a second one,
    /// inside the CLI, would turn the next line into a comment.
    pub fn enter_cli(&mut self) -> anyhow::Result<()> {
        self.wait_answering(Duration::from_secs(20))?;
        self.cli_exchange(b"#", Duration::from_secs(3))
            .context("entering the firmware's CLI")?;
        Ok(())
    }

    /// One CLI line and its output.
    pub fn cli(&mut self, line: &str) -> anyhow::Result<String> {
        self.cli_exchange(format!("{line}\r").as_bytes(), Duration::from_secs(3))
            .with_context(|| format!("firmware CLI line {line:?}"))
    }

    /// `save`: writes the configuration; the SITL then exits (its reboot).
    pub fn save(&mut self) -> anyhow::Result<()> {
        self.stream.write_all(b"save\r")?;
        Ok(())
    }
}

fn find(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).position(|w| w == needle)
}
