//! The controller kinds and their one string form, used on every command line, in every
//! config file and in the supervisor's swap arguments.

pub use dualcam_ipc::ControllerKind;

/// Every kind with its name, in wire order.
pub const KINDS: [(ControllerKind, &str); 3] = [
    (ControllerKind::Pd, "pd"),
    (ControllerKind::Backstepping, "backstepping"),
    (ControllerKind::FeedbackLinearising, "feedback-linearising"),
];

/// The name of `kind` (`pd`, `backstepping`, `feedback-linearising`).
pub fn name(kind: ControllerKind) -> &'static str {
    KINDS
        .iter()
        .find(|(k, _)| *k == kind)
        .map_or("pd", |(_, n)| n)
}

/// A kind from its name; the error lists the names.
pub fn parse(s: &str) -> Result<ControllerKind, String> {
    KINDS
        .iter()
        .find(|(_, n)| *n == s.trim())
        .map(|(k, _)| *k)
        .ok_or_else(|| {
            format!(
                "unknown controller {s:?}: {}",
                KINDS.map(|(_, n)| n).join(", ")
            )
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_kind_has_one_name_that_parses_back() {
        for (k, n) in KINDS {
            assert_eq!(name(k), n);
            assert_eq!(parse(n), Ok(k));
        }
        let e = parse("pid").unwrap_err();
        assert!(
            e.contains("pid") && e.contains("feedback-linearising"),
            "{e}"
        );
    }
}
