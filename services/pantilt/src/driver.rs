//! The head's driver: the [`Session`] over a serial port (9600 8N1, as the EVI-D30 wants),
//! reopened when it goes away. One [`Driver::step`] writes what the session asks, reads
//! what came (waiting at most `read_wait`), and returns what it meant.

use std::io::{Read, Write};
use std::time::{Duration, Instant};

use crate::session::{Config, Link, Note, Session};
use crate::visca::{Command, evi_d30};

/// A head on a serial port.
pub struct Driver {
    path: String,
    port: Option<Box<dyn serialport::SerialPort>>,
    session: Session,
    start: Instant,
    reopen_at: f64,
    read_wait: Duration,
    /// The last failure of the port itself (opening, reading, writing), naming it.
    pub port_error: Option<String>,
}

impl std::fmt::Debug for Driver {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Driver")
            .field("path", &self.path)
            .field("link", self.session.link())
            .finish_non_exhaustive()
    }
}

impl Driver {
    /// A driver for the head at `path`; the port is opened on the first step (and again
    /// after it fails, every `reconnect_s`).
    pub fn new(path: &str, cfg: Config) -> Self {
        Self {
            path: path.to_string(),
            port: None,
            session: Session::new(cfg),
            start: Instant::now(),
            reopen_at: 0.0,
            read_wait: Duration::from_millis(5),
            port_error: None,
        }
    }

    /// Seconds on the driver's clock (the session's stamps are on it).
    pub fn now(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    /// The session (its link, its counts, the angles at an instant).
    pub fn session(&self) -> &Session {
        &self.session
    }

    /// Asks for a motion.
    pub fn command(&mut self, c: Command) {
        self.session.command(c);
    }

    fn fail(&mut self, what: &str, e: impl std::fmt::Display, now: f64) -> Note {
        let why = format!("{}: {what}: {e}", self.path);
        self.port = None;
        self.port_error = Some(why.clone());
        self.reopen_at = now + 1.0;
        self.session.on_disconnect(&why, now)
    }

    /// One turn: reopen the port if it is due, write, read, interpret.
    pub fn step(&mut self) -> Vec<Note> {
        let mut notes = Vec::new();
        let now = self.now();
        if self.port.is_none() {
            if now < self.reopen_at {
                std::thread::sleep(self.read_wait);
                return notes;
            }
            match serialport::new(&self.path, evi_d30::BAUD)
                .data_bits(serialport::DataBits::Eight)
                .parity(serialport::Parity::None)
                .stop_bits(serialport::StopBits::One)
                .flow_control(serialport::FlowControl::None)
                .timeout(self.read_wait)
                .open()
            {
                Ok(p) => {
                    self.port = Some(p);
                    self.port_error = None;
                }
                Err(e) => {
                    let why = format!(
                        "{}: cannot open it ({e}); is the head plugged in and the path right?",
                        self.path
                    );
                    self.port_error = Some(why);
                    self.reopen_at = now + 1.0;
                    return notes;
                }
            }
        }
        let (out, n) = self.session.poll(now);
        notes.extend(n);
        if let Some(bytes) = out
            && let Some(p) = self.port.as_mut()
            && let Err(e) = p.write_all(&bytes).and_then(|_| p.flush())
        {
            notes.push(self.fail("writing", e, now));
            return notes;
        }
        let mut buf = [0u8; 64];
        let Some(p) = self.port.as_mut() else {
            return notes;
        };
        match p.read(&mut buf) {
            Ok(0) => {}
            Ok(n) => notes.extend(self.session.on_bytes(&buf[..n], self.now())),
            // a signal (the stop's SIGTERM) interrupting the wait is no fault of the line
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::TimedOut | std::io::ErrorKind::Interrupted
                ) => {}
            Err(e) => notes.push(self.fail("reading", e, now)),
        }
        notes
    }

    /// Steps until `cond` holds of a note or of the driver, or `timeout` passes; every
    /// note seen.
    pub fn step_until(
        &mut self,
        timeout: Duration,
        mut cond: impl FnMut(&Driver, &[Note]) -> bool,
    ) -> (bool, Vec<Note>) {
        let end = Instant::now() + timeout;
        let mut seen = Vec::new();
        while Instant::now() < end {
            let n = self.step();
            seen.extend(n);
            if cond(self, &seen) {
                return (true, seen);
            }
        }
        (false, seen)
    }

    /// Whether the head answers.
    pub fn ready(&self) -> bool {
        self.port.is_some() && *self.session.link() == Link::Ready
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pty::SimPort;
    use crate::visca::Speed;

    #[test]
    fn the_driver_drives_the_simulated_head_through_a_pty() {
        let sim = SimPort::start().unwrap();
        let mut d = Driver::new(sim.path(), Config::default());
        let (ok, notes) = d.step_until(Duration::from_secs(5), |d, _| d.ready());
        assert!(ok, "never ready: {notes:?} {:?}", d.port_error);
        d.command(Command::Absolute(
            Speed::MAX,
            evi_d30::pan_units(-40.0),
            evi_d30::tilt_units(10.0),
        ));
        let (ok, notes) = d.step_until(Duration::from_secs(5), |_, n| {
            n.iter().any(|x| matches!(x, Note::Completed(_)))
        });
        assert!(ok, "the move never completed: {notes:?}");
        let (p, t) = sim.device().head.angles();
        assert!(
            (p + 40.0).abs() < 1e-6 && (t - 10.0).abs() < 1e-6,
            "head at {p}, {t}"
        );
        // the measured angles follow within a reply or two
        let (ok, _) = d.step_until(Duration::from_secs(2), |d, _| {
            d.session()
                .angles_at(d.now() - 0.1)
                .is_some_and(|(p, t)| (p + 40.0).abs() < 0.2 && (t - 10.0).abs() < 0.2)
        });
        assert!(ok, "the measured angles never reached the head's");
        assert_eq!(d.session().counts.unexpected, 0);
    }

    #[test]
    fn a_silent_head_is_lost_and_found_and_a_pulled_cable_is_named() {
        let mut sim = SimPort::start().unwrap();
        let mut d = Driver::new(sim.path(), Config::default());
        assert!(d.step_until(Duration::from_secs(5), |d, _| d.ready()).0);
        sim.device().silent = true;
        let (ok, notes) = d.step_until(Duration::from_secs(5), |d, _| {
            matches!(d.session().link(), Link::Lost { .. })
        });
        assert!(ok, "never lost: {notes:?}");
        sim.device().silent = false;
        let (ok, notes) = d.step_until(Duration::from_secs(5), |d, _| d.ready());
        assert!(ok, "never found again: {notes:?}");
        // the cable: reads or writes fail, the path no longer opens, and the error says so
        let path = sim.path().to_string();
        sim.unplug();
        drop(sim);
        let (ok, notes) = d.step_until(Duration::from_secs(5), |d, _| {
            d.port_error
                .as_deref()
                .is_some_and(|e| e.contains("cannot open"))
        });
        assert!(ok, "{notes:?} {:?}", d.port_error);
        assert!(d.port_error.as_deref().unwrap().contains(&path));
        assert!(!d.ready());
    }
}
