//! The controller config file: which controller and its gains, for `dualcam-controller
//! --config FILE` and `dualcam swap controller --config FILE`.
//!
//! ```toml
//! controller = "pd"            # pd | backstepping | feedback-linearising (optional)
//! [pd]                         # any gains left out keep their defaults
//! kp = 0.12
//! [backstepping]
//! k = 1.2
//! [feedback-linearising]
//! kp-tilt = 40.0
//! ```
//!
//! Unknown keys are refused, every gain must be finite and positive (TiltMax below π/2), and
//! every error names the file and the key.

use std::path::Path;

use dualcam_ipc::ControllerKind;
use serde::Deserialize;

use crate::backstepping::BacksteppingGains;
use crate::feedback_lin::FlGains;
use crate::pd::PdGains;
use crate::{AltitudeYawGains, Controller};

/// A checked controller config.
#[derive(Debug, Clone, Copy, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct ControllerConfig {
    /// The controller the file asks for, when it names one.
    #[serde(deserialize_with = "kind_of")]
    pub controller: Option<ControllerKind>,
    pub pd: PdGains,
    pub backstepping: BacksteppingGains,
    pub feedback_linearising: FlGains,
}

fn kind_of<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<ControllerKind>, D::Error> {
    let s = String::deserialize(d)?;
    dualcam_model::kind::parse(&s)
        .map(Some)
        .map_err(serde::de::Error::custom)
}

/// A config error: the file, the key (when known) and what is wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}: {key}: {message}")]
pub struct ConfigError {
    pub file: String,
    pub key: String,
    pub message: String,
}

/// The largest gain a config may give.
pub const MAX_GAIN: f64 = 1_000.0;

impl ControllerConfig {
    /// Reads and checks `path`.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
            file: path.display().to_string(),
            key: "(file)".into(),
            message: format!("cannot read the controller config: {e}"),
        })?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Parses and checks config text; `file` names it in errors.
    pub fn parse(text: &str, file: &str) -> Result<Self, ConfigError> {
        let err = |key: &str, message: String| ConfigError {
            file: file.to_string(),
            key: key.to_string(),
            message,
        };
        let c: ControllerConfig = dualcam_model::config::parse(text, file).map_err(|e| {
            let at = if e.key.is_empty() {
                format!("line {}", e.line)
            } else {
                format!("line {}: {}", e.line, e.key)
            };
            err(&at, e.message)
        })?;
        let ay = |t: &str, g: &AltitudeYawGains| -> Vec<(String, f64)> {
            [
                ("kp-z", g.kp_z),
                ("kd-z", g.kd_z),
                ("kp-yaw", g.kp_yaw),
                ("kd-yaw", g.kd_yaw),
            ]
            .into_iter()
            .map(|(k, v)| (format!("{t}.altitude-yaw.{k}"), v))
            .collect()
        };
        let mut gains: Vec<(String, f64)> = vec![
            ("pd.kp".into(), c.pd.kp),
            ("pd.kd".into(), c.pd.kd),
            ("pd.kp-tilt".into(), c.pd.kp_tilt),
            ("pd.kd-tilt".into(), c.pd.kd_tilt),
            ("pd.tilt-max".into(), c.pd.tilt_max),
            ("backstepping.k".into(), c.backstepping.k),
            (
                "feedback-linearising.kp-tilt".into(),
                c.feedback_linearising.kp_tilt,
            ),
            (
                "feedback-linearising.kd-tilt".into(),
                c.feedback_linearising.kd_tilt,
            ),
        ];
        gains.extend(ay("pd", &c.pd.altitude_yaw));
        gains.extend(ay("backstepping", &c.backstepping.altitude_yaw));
        gains.extend(ay(
            "feedback-linearising",
            &c.feedback_linearising.altitude_yaw,
        ));
        for (k, v) in gains {
            // far above any stable gain of this vehicle (the shipped ones are at most 40); a
            // larger one is a typo that would saturate every command
            if !v.is_finite() || v <= 0.0 || v > MAX_GAIN {
                return Err(err(
                    &k,
                    format!("{v} must be a finite positive number of at most {MAX_GAIN}"),
                ));
            }
        }
        if c.pd.tilt_max >= std::f64::consts::FRAC_PI_2 {
            return Err(err(
                "pd.tilt-max",
                format!("{} rad must be below π/2", c.pd.tilt_max),
            ));
        }
        Ok(c)
    }

    /// The controller of `kind` with this config's gains.
    pub fn make(
        &self,
        kind: ControllerKind,
        p: dualcam_model::QuadParams,
    ) -> Box<dyn Controller + Send> {
        match kind {
            ControllerKind::Pd => Box::new(crate::pd::Pd::new(p, self.pd)),
            ControllerKind::Backstepping => {
                Box::new(crate::backstepping::Backstepping::new(p, self.backstepping))
            }
            ControllerKind::FeedbackLinearising => Box::new(
                crate::feedback_lin::FeedbackLinearising::new(p, self.feedback_linearising),
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_config_sets_kind_and_gains_and_keeps_the_other_defaults() {
        let c = ControllerConfig::parse(
            "controller = \"pd\"\n[pd]\nkp = 0.2\n[backstepping]\nk = 1.5\n",
            "c.toml",
        )
        .unwrap();
        assert_eq!(c.controller, Some(ControllerKind::Pd));
        assert_eq!(c.pd.kp, 0.2);
        assert_eq!(c.pd.kd, PdGains::default().kd);
        assert_eq!(c.backstepping.k, 1.5);
        assert_eq!(c.feedback_linearising, FlGains::default());
        assert_eq!(
            ControllerConfig::parse("", "c.toml").unwrap(),
            Default::default()
        );
    }

    #[test]
    fn bad_configs_name_the_file_and_key() {
        for (text, key) in [
            ("controller = \"pid\"", "line 1"),
            ("[pd]\nkp = -1.0", "pd.kp"),
            ("[pd]\ntilt-max = 2.0", "pd.tilt-max"),
            ("[backstepping]\nk = nan", "backstepping.k"),
            ("[backstepping]\nk = 1e308", "backstepping.k"),
            ("[backstepping]\ngain = 1.0", "line 2: gain"),
            ("[pd.altitude-yaw]\nkp-z = 0.0", "pd.altitude-yaw.kp-z"),
            ("speed = 3", "line 1: speed"),
        ] {
            let e = ControllerConfig::parse(text, "c.toml").unwrap_err();
            assert_eq!(e.file, "c.toml", "{text}");
            assert_eq!(e.key, key, "{text}: {e}");
        }
        let e = ControllerConfig::parse("controller = \"pid\"", "c.toml").unwrap_err();
        assert!(e.message.contains("pd, backstepping"), "{e}");
    }

    #[test]
    fn the_shipped_configs_check() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/controllers");
        let mut n = 0;
        for f in std::fs::read_dir(&dir).unwrap() {
            let f = f.unwrap().path();
            let c = ControllerConfig::load(&f).unwrap_or_else(|e| panic!("{e}"));
            assert!(
                c.controller.is_some(),
                "{} names its controller",
                f.display()
            );
            n += 1;
        }
        assert!(n >= 2);
    }
}
