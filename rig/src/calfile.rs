//! Calibration files as `rig` uses them: loaded once with their SHA-256,
//! stored in a recording (`rig.calibration`), found again in one, checked
//! against the recording's board and rig, and turned into what the pipeline
//! applies ([`Applied`]). The math is in the `calib` crate.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{anyhow, Context, Result};
use calib::{Calibration, Corrector};
use drivers::SourceInfo;
use estimator::Geometry;
use sha2::{Digest, Sha256};

use crate::recording::RunMeta;

/// Name of the metadata record holding the calibration a recording was made with.
pub const META_CALIBRATION: &str = "rig.calibration";

/// Hex SHA-256 of `bytes`.
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// A calibration file as read: parsed, with its text, origin and hash.
#[derive(Debug, Clone)]
pub struct Loaded {
    /// The calibration.
    pub cal: Calibration,
    /// Its text, as stored in recordings.
    pub text: String,
    /// Where it came from (a path, or the recording that stored it).
    pub origin: String,
    /// SHA-256 of the text.
    pub sha256: String,
}

impl Loaded {
    /// Reads and checks `path`.
    pub fn load(path: &Path) -> Result<Self> {
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read calibration file {origin}"))?;
        Self::parse(text, origin)
    }

    fn parse(text: String, origin: String) -> Result<Self> {
        let cal = Calibration::parse(&text, &origin)?;
        Ok(Self {
            sha256: sha256_hex(text.as_bytes()),
            cal,
            text,
            origin,
        })
    }

    /// The `rig.calibration` record's entries.
    pub fn metadata(&self) -> BTreeMap<String, String> {
        BTreeMap::from([
            ("toml".into(), self.text.clone()),
            ("sha256".into(), self.sha256.clone()),
            ("origin".into(), self.origin.clone()),
        ])
    }

    /// The calibration of a `rig.calibration` record's `entries`, read
    /// from the recording `name`.
    pub fn from_entries(entries: &BTreeMap<String, String>, name: &str) -> Result<Self> {
        let text = entries
            .get("toml")
            .ok_or_else(|| anyhow!("{name}: {META_CALIBRATION} has no `toml` entry"))?;
        let origin = format!(
            "{name} (stored calibration, from {})",
            entries.get("origin").map_or("?", String::as_str)
        );
        let loaded = Self::parse(text.clone(), origin)?;
        if let Some(sha) = entries.get("sha256") {
            if *sha != loaded.sha256 {
                return Err(anyhow!(
                    "{name}: the stored calibration's SHA-256 {sha} does not match its text ({}): the recording is damaged",
                    loaded.sha256
                ));
            }
        }
        Ok(loaded)
    }

    /// Checks board and rig, then the corrections for `nominal`.
    pub fn applied(&self, board: &str, nominal: &Geometry) -> Result<Applied> {
        self.cal
            .check_identity(board, nominal)
            .with_context(|| format!("calibration {}", self.origin))?;
        Ok(Applied {
            corrector: self.cal.corrector(nominal)?,
            zero_offset_rad: self.cal.resolver_zero_offset_rad,
            zero_sigma_rad: self.cal.provenance.resolver_zero_sigma_rad,
            note: format!("{} (sha256 {})", self.origin, &self.sha256[..16]),
        })
    }
}

/// A calibration ready for the pipeline.
#[derive(Debug, Clone)]
pub struct Applied {
    /// Channel and geometry corrections.
    pub corrector: Corrector,
    /// The resolver zero offset, rad (replaces the rest-phase estimate).
    pub zero_offset_rad: f64,
    /// Its standard deviation, rad.
    pub zero_sigma_rad: f64,
    /// Which calibration, for reports.
    pub note: String,
}

/// The board's identity as a calibration names it. The ICD gives the
/// board no serial number: a simulated board is its board file (hash), a
/// real board its firmware version, the best the protocol offers.
pub fn board_identity(
    info: Option<&SourceInfo>,
    source: Option<&str>,
    board_toml: Option<&str>,
) -> String {
    let simulated = info.map_or_else(
        || source.is_some_and(|s| s.starts_with("mock:")),
        |i| i.backend == "mock",
    );
    if simulated {
        match board_toml {
            Some(t) => format!("sim-board sha256:{}", &sha256_hex(t.as_bytes())[..16]),
            None => "sim-board default".into(),
        }
    } else {
        format!(
            "board firmware {}",
            info.and_then(|i| i.firmware.as_deref())
                .unwrap_or("unknown")
        )
    }
}

/// The identity of the board a recording was made with.
pub fn recording_board(meta: &RunMeta) -> String {
    board_identity(
        meta.source_info.as_ref(),
        meta.source.as_deref(),
        meta.board_toml.as_deref(),
    )
}
