//! What a recording keeps and how it is compressed: the settings a manifest's `[record]`
//! and the recorder's arguments name.
//!
//! - [`FramePolicy`]: every frame's image, one in N, or none (the frame's header, with its
//!   trace, is recorded whatever the policy, so the seq stays contiguous);
//! - [`Compress`]: the MCAP chunk compression.

use std::fmt;
use std::str::FromStr;

use serde::Serialize;

/// Which frames' images are written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FramePolicy {
    /// Every frame.
    All,
    /// The frames whose seq is a multiple of N (N ≥ 2).
    Every(u64),
    /// None (headers only).
    None,
}

impl FramePolicy {
    /// Whether frame `seq`'s image is written.
    pub fn keeps(self, seq: u64) -> bool {
        match self {
            Self::All => true,
            Self::Every(n) => seq.is_multiple_of(n),
            Self::None => false,
        }
    }
}

impl FromStr for FramePolicy {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || {
            format!("frames {s:?}: all, none or every:N with N a whole number from 1 to 1000000")
        };
        match s {
            "all" => Ok(Self::All),
            "none" => Ok(Self::None),
            _ => {
                let n: u64 = s
                    .strip_prefix("every:")
                    .ok_or_else(bad)?
                    .parse()
                    .map_err(|_| bad())?;
                match n {
                    1 => Ok(Self::All),
                    2..=1_000_000 => Ok(Self::Every(n)),
                    _ => Err(bad()),
                }
            }
        }
    }
}

impl fmt::Display for FramePolicy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::All => write!(f, "all"),
            Self::Every(n) => write!(f, "every:{n}"),
            Self::None => write!(f, "none"),
        }
    }
}

/// MCAP chunk compression.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Compress {
    /// Uncompressed chunks.
    None,
    /// LZ4 (fast).
    Lz4,
    /// Zstandard (smaller).
    Zstd,
}

impl Compress {
    /// The name `--compress` and the manifest's `[record]` take.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::Lz4 => "lz4",
            Self::Zstd => "zstd",
        }
    }

    /// The `mcap` crate's setting.
    pub fn mcap(self) -> Option<mcap::Compression> {
        match self {
            Self::None => None,
            Self::Lz4 => Some(mcap::Compression::Lz4),
            Self::Zstd => Some(mcap::Compression::Zstd),
        }
    }
}

impl FromStr for Compress {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "none" => Ok(Self::None),
            "lz4" => Ok(Self::Lz4),
            "zstd" => Ok(Self::Zstd),
            _ => Err(format!("compress {s:?}: none, lz4 or zstd")),
        }
    }
}
