//! A robot's route: straight segments, arcs and stops, each moving one at its own speed.
//!
//! ```toml
//! repeat = true          # drive it again from the start when it ends (default false)
//! [[segment]]
//! kind = "stop"          # wait, s
//! duration = 4.0
//! [[segment]]
//! kind = "straight"      # drive ahead, m, at speed m/s
//! length = 2.0
//! speed = 0.3
//! [[segment]]
//! kind = "arc"           # turn on a circle of radius m through angle-deg (+ left, − right)
//! radius = 1.0
//! angle-deg = 180.0
//! speed = 0.3
//! ```
//!
//! The [`Follower`] drives it as a robot would, from its own odometry: the distance and the
//! time it has done on each segment, slowing down to stop where a stop or the route's end
//! comes.

use serde::Deserialize;

use dualcam_model::config::{self, ConfigError, Range};

/// One segment of a route.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Segment {
    /// Drive ahead `length` m at `speed` m/s.
    #[serde(rename_all = "kebab-case")]
    Straight { length: f64, speed: f64 },
    /// Turn on a circle of `radius` m through `angle_deg` (left positive) at `speed` m/s.
    #[serde(rename_all = "kebab-case")]
    Arc {
        radius: f64,
        angle_deg: f64,
        speed: f64,
    },
    /// Stand still for `duration` s.
    Stop { duration: f64 },
}

impl Segment {
    /// Its length in its own measure: metres driven, or seconds stood.
    pub fn extent(&self) -> f64 {
        match *self {
            Segment::Straight { length, .. } => length,
            Segment::Arc {
                radius, angle_deg, ..
            } => radius * angle_deg.to_radians().abs(),
            Segment::Stop { duration } => duration,
        }
    }

    /// Its speed, m/s (0 for a stop).
    pub fn speed(&self) -> f64 {
        match *self {
            Segment::Straight { speed, .. } | Segment::Arc { speed, .. } => speed,
            Segment::Stop { .. } => 0.0,
        }
    }

    /// Its curvature, 1/m (left positive).
    pub fn curvature(&self) -> f64 {
        match *self {
            Segment::Arc {
                radius, angle_deg, ..
            } => angle_deg.signum() / radius,
            _ => 0.0,
        }
    }
}

/// A checked route.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Route {
    #[serde(default)]
    pub repeat: bool,
    #[serde(rename = "segment")]
    pub segments: Vec<Segment>,
}

impl Route {
    /// A robot that stands still for ever.
    pub fn still() -> Self {
        Self {
            repeat: true,
            segments: vec![Segment::Stop { duration: 3600.0 }],
        }
    }

    /// Reads and checks a route file.
    pub fn load(path: &std::path::Path) -> Result<Self, ConfigError> {
        let (r, text): (Route, String) = config::load(path)?;
        r.check(&text, &path.display().to_string())?;
        Ok(r)
    }

    /// Parses and checks a route text; `file` names it in errors.
    pub fn parse(text: &str, file: &str) -> Result<Self, ConfigError> {
        let r: Route = config::parse(text, file)?;
        r.check(text, file)?;
        Ok(r)
    }

    /// The same route with every moving segment at `speed` m/s.
    pub fn at_speed(mut self, speed: f64) -> Self {
        for s in &mut self.segments {
            match s {
                Segment::Straight { speed: v, .. } | Segment::Arc { speed: v, .. } => *v = speed,
                Segment::Stop { .. } => {}
            }
        }
        self
    }

    fn check(&self, text: &str, file: &str) -> Result<(), ConfigError> {
        let line_of = |i: usize| {
            text.lines()
                .enumerate()
                .filter(|(_, l)| l.trim_start().starts_with("[[segment]]"))
                .nth(i)
                .map_or(0, |(n, _)| n + 1)
        };
        let bad = |i: usize, msg: String| ConfigError {
            file: file.into(),
            line: line_of(i),
            key: format!("segment[{i}]"),
            message: msg,
        };
        if self.segments.is_empty() {
            return Err(ConfigError::at(
                file,
                text,
                "segment",
                "a route needs at least one [[segment]]",
            ));
        }
        if self.repeat && self.segments.iter().all(|s| s.extent() <= 0.0) {
            return Err(bad(0, "a repeated route must take some time".into()));
        }
        for (i, s) in self.segments.iter().enumerate() {
            // every number's range, declared once per segment kind
            let ranges = match *s {
                Segment::Straight { length, speed } => vec![
                    Range::closed("length", length, 0.0, 1000.0, "m"),
                    Range::closed("speed", speed, 0.01, 10.0, "m/s"),
                ],
                Segment::Arc {
                    radius,
                    angle_deg,
                    speed,
                } => vec![
                    Range::closed("radius", radius, 0.1, 1000.0, "m"),
                    Range::closed("angle-deg", angle_deg, -3600.0, 3600.0, "deg"),
                    Range::closed("speed", speed, 0.01, 10.0, "m/s"),
                ],
                Segment::Stop { duration } => {
                    vec![Range::closed("duration", duration, 0.0, 86_400.0, "s")]
                }
            };
            if let Some((key, msg)) = config::out_of_range(&ranges) {
                return Err(bad(i, format!("{key} = {msg}")));
            }
        }
        Ok(())
    }
}

/// What the follower asks the wheels for.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Command {
    /// Forward speed, m/s.
    pub speed: f64,
    /// Turn rate, rad/s (left positive).
    pub turn_rate: f64,
}

/// Drives a route from the robot's odometry.
#[derive(Debug, Clone)]
pub struct Follower {
    route: Route,
    index: usize,
    /// Done on the current segment: m driven (or s stood).
    progress: f64,
    finished: bool,
    /// Segments completed since the start.
    pub completed: u64,
}

impl Follower {
    /// At the start of `route`.
    pub fn new(route: Route) -> Self {
        Self {
            route,
            index: 0,
            progress: 0.0,
            finished: false,
            completed: 0,
        }
    }

    /// The segment being driven (None: the route has ended).
    pub fn segment(&self) -> Option<&Segment> {
        (!self.finished).then(|| &self.route.segments[self.index])
    }

    /// True when a route that does not repeat has ended.
    pub fn finished(&self) -> bool {
        self.finished
    }

    /// The metres of driving left before the robot must stand (a stop or the end), from the
    /// current segment on; at most `horizon`.
    fn distance_to_stop(&self, horizon: f64) -> f64 {
        let n = self.route.segments.len();
        let mut left = 0.0;
        for k in 0..=n {
            let i = self.index + k;
            if i >= n && !self.route.repeat {
                return left;
            }
            let s = &self.route.segments[i % n];
            if matches!(s, Segment::Stop { duration } if *duration > 0.0) {
                return left;
            }
            left += s.extent() - if k == 0 { self.progress } else { 0.0 };
            if left >= horizon {
                return horizon;
            }
        }
        horizon
    }

    /// Advances by what the odometry measured over `dt` (forward speed, m/s, and turn rate,
    /// rad/s) and returns the next command; `max_accel` (m/s²) sets where it slows to stop.
    /// An arc is done when the robot has turned its angle (so that the heading after it is
    /// right whatever the turn's ramp cost in position), a straight when it has driven it.
    pub fn step(
        &mut self,
        odometry_speed: f64,
        odometry_turn_rate: f64,
        dt: f64,
        max_accel: f64,
        max_turn_accel: f64,
    ) -> Command {
        if self.finished {
            return Command::default();
        }
        let n = self.route.segments.len();
        let seg = self.route.segments[self.index];
        self.progress += match seg {
            Segment::Stop { .. } => dt,
            // the turn in the arc's own direction (a turn left over from an arc the other
            // way is no progress)
            Segment::Arc {
                radius, angle_deg, ..
            } => (odometry_turn_rate * angle_deg.signum()).max(0.0) * radius * dt,
            Segment::Straight { .. } => odometry_speed.abs() * dt,
        };
        // skip every segment that is done (a zero-length one included)
        let mut guard = 0;
        while self.progress >= self.route.segments[self.index].extent() && guard <= n {
            self.progress -= self.route.segments[self.index].extent();
            self.completed += 1;
            guard += 1;
            if self.index + 1 == n && !self.route.repeat {
                self.finished = true;
                return Command::default();
            }
            self.index = (self.index + 1) % n;
        }
        let seg = self.route.segments[self.index];
        if let Segment::Stop { .. } = seg {
            return Command::default();
        }
        // slow down to stand at the next stop: v² = 2 a d, a little short of the limit
        let stop_in = self.distance_to_stop(seg.speed().powi(2) / max_accel + 1.0);
        let speed = seg
            .speed()
            .min((2.0 * 0.8 * max_accel * stop_in).sqrt())
            .max(0.02f64.min(seg.speed()));
        let mut turn_rate = speed * seg.curvature();
        if let Segment::Arc { radius, .. } = seg {
            // unwind the turn before the arc's end, down to the next segment's rate, so that
            // the heading does not overshoot: ω² ≤ ω_next² + 2 α θ_left
            let next = &self.route.segments[(self.index + 1) % n];
            let w_next = if self.index + 1 == n && !self.route.repeat {
                0.0
            } else {
                next.speed().min(speed) * next.curvature()
            };
            let left = (seg.extent() - self.progress).max(0.0) / radius;
            let w_max = (w_next * w_next + 2.0 * 0.8 * max_turn_accel * left).sqrt();
            turn_rate = turn_rate.clamp(-w_max, w_max);
        }
        Command { speed, turn_rate }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ROUTE: &str = "repeat = false\n[[segment]]\nkind = \"stop\"\nduration = 1.0\n[[segment]]\nkind = \"straight\"\nlength = 1.0\nspeed = 0.5\n[[segment]]\nkind = \"arc\"\nradius = 1.0\nangle-deg = -90.0\nspeed = 0.5\n";

    #[test]
    fn a_route_file_is_read_and_a_bad_number_named_by_segment_and_line() {
        let r = Route::parse(ROUTE, "r.toml").unwrap();
        assert_eq!(r.segments.len(), 3);
        assert!((r.segments[2].extent() - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert_eq!(r.segments[2].curvature(), -1.0);
        let bad = ROUTE.replace("radius = 1.0", "radius = 0.0");
        let e = Route::parse(&bad, "r.toml").unwrap_err();
        assert_eq!((e.line, e.key.as_str()), (9, "segment[2]"));
        assert!(e.message.contains("radius"), "{e}");
        let e = Route::parse("[[segment]]\nkind = \"hop\"\n", "r.toml").unwrap_err();
        assert!(e.to_string().contains("hop"), "{e}");
        let e = Route::parse("segment = []\n", "r.toml").unwrap_err();
        assert!(e.message.contains("at least one"), "{e}");
    }

    #[test]
    fn the_follower_stands_drives_turns_and_slows_for_the_end() {
        let mut f = Follower::new(Route::parse(ROUTE, "r.toml").unwrap());
        let dt = 0.01;
        let mut speed = 0.0;
        let mut c_turn = 0.0;
        let mut t = 0.0;
        let mut saw_turn = false;
        let mut max_speed: f64 = 0.0;
        while !f.finished() && t < 100.0 {
            let c = f.step(speed, c_turn, dt, 0.5, 3.0);
            c_turn = c.turn_rate;
            if t < 0.99 {
                assert_eq!(c, Command::default(), "stands for the stop at {t}");
            }
            saw_turn |= c.turn_rate < -0.01;
            // an ideal robot: the odometry reads the command
            speed = c.speed;
            max_speed = max_speed.max(speed);
            t += dt;
        }
        assert!(f.finished() && saw_turn);
        assert!((max_speed - 0.5).abs() < 1e-9);
        // 1 s, then 1 + π/2 m at ≤ 0.5 m/s with the slowing at the end
        assert!(t > 1.0 + (1.0 + std::f64::consts::FRAC_PI_2) / 0.5, "{t}");
        assert!(
            t < 1.0 + (1.0 + std::f64::consts::FRAC_PI_2) / 0.5 + 2.0,
            "{t}"
        );
        assert_eq!(f.completed, 3);
    }

    #[test]
    fn a_repeated_route_goes_on_and_a_speed_can_be_set_for_all() {
        let r = Route::parse(&ROUTE.replace("repeat = false", "repeat = true"), "r.toml")
            .unwrap()
            .at_speed(0.3);
        assert!(
            r.segments
                .iter()
                .all(|s| s.speed() == 0.0 || s.speed() == 0.3)
        );
        let mut f = Follower::new(r);
        let mut c = Command::default();
        for _ in 0..100_000 {
            c = f.step(c.speed, c.turn_rate, 0.01, 0.5, 3.0);
        }
        assert!(!f.finished() && f.completed > 6, "{}", f.completed);
    }
}
