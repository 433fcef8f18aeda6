//! The table file: a [`CalibratedModel`] on disk.
//!
//! Layout (all integers little-endian):
//!
//! | offset | size | content |
//! |---|---|---|
//! | 0 | 8 | magic `PMTEMPT\0` |
//! | 8 | 4 | format version (u32), see [`FORMAT_VERSION`] |
//! | 12 | 4 | header length H (u32) |
//! | 16 | 4 | payload length P (u32) |
//! | 20 | H | header: [`FileHeader`] (motor id, creation info), bincode v2 |
//! | 20+H | P | payload of that version, bincode v2 |
//! | 20+H+P | 4 | CRC-32 (IEEE) of every byte before it |
//!
//! The header layout is the same in every version, so a tool can say which motor and
//! tool a file came from even when it cannot read the payload. The payload is decoded
//! by version into [`Payload`]; a new version adds a variant and a conversion to the
//! current [`CalibratedModel`], and old files keep loading. bincode is not
//! self-describing: the v1 payload layout is the serde layout of [`ParameterSets`],
//! [`ParameterSigma`] and [`VoltageErrorTable`] as of format 1, pinned by the
//! `v1_fixture_still_loads` test. Whoever changes those types must first copy their v1
//! form into a frozen `PayloadV1` here.
//!
//! Versions:
//! * 1: parameters, parameter sigmas, voltage-error tables.
//! * 2: version 1 followed by the model extension ([`ModelExtension`], the terms
//!   `pmtemp diagnose` adds) and the calibration channel references
//!   ([`ChannelReference`]). A version 1 file loads with an empty extension and no
//!   references, and estimates exactly as before.
//! * 3: version 2 followed by the optional thermal model ([`ThermalModel`], identified
//!   by `pmtemp calibrate --thermal-data`). Version 1 and 2 files load without one;
//!   the estimator's fusion then runs with its random-walk prediction.
//! * 4: version 3 followed by the optional magnet heating rate of the calibration
//!   recordings ([`MagnetHeatingRate`]). Older files load without one; the fusion
//!   filter then uses the configured heating-rate noise.
//!
//! Every check runs before any content is trusted: length, magic, version, exact size,
//! checksum, decoding (with an allocation limit), then [`CalibratedModel::validate`].

use crate::extension::{ChannelReference, ModelExtension};
use crate::model::{CalibratedModel, CreationInfo, ModelError, ParameterSigma};
use crate::params::ParameterSets;
use crate::thermal::{MagnetHeatingRate, ThermalModel};
use crate::voltage_error::VoltageErrorTable;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// First 8 bytes of every table file.
pub const MAGIC: [u8; 8] = *b"PMTEMPT\0";
/// Version this build writes.
pub const FORMAT_VERSION: u32 = 4;
/// Versions this build reads.
pub const SUPPORTED_VERSIONS: &[u32] = &[1, 2, 3, 4];
/// Conventional file name extension.
pub const FILE_EXTENSION: &str = "pmtt";

const PREFIX_LEN: usize = 20;
const CRC_LEN: usize = 4;
/// Upper bound for any decoded allocation; real tables are a few hundred KiB.
const DECODE_LIMIT_BYTES: usize = 64 << 20;

/// Why a table file was refused.
#[derive(Debug, thiserror::Error)]
pub enum TableFileError {
    #[error("cannot read table file {}: {source}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot write table file {}: {source}", path.display())]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    /// Another error, in the named file.
    #[error("table file {}: {error}", path.display())]
    InFile {
        path: PathBuf,
        error: Box<TableFileError>,
    },
    #[error(
        "not a pmtemp table file: it starts with {found:02x?}, a table file starts with \"PMTEMPT\\0\""
    )]
    BadMagic { found: Vec<u8> },
    #[error("truncated table file: {found} bytes, expected {expected}")]
    Truncated { expected: usize, found: usize },
    #[error(
        "table file has {found} bytes, expected {expected}: unexpected data after the checksum"
    )]
    TrailingData { expected: usize, found: usize },
    #[error(
        "table file format version {found} is not supported (this build reads {supported:?}); use the pmtemp that wrote it or recalibrate"
    )]
    UnsupportedVersion {
        found: u32,
        supported: &'static [u32],
    },
    #[error("corrupted table file: checksum {computed:08x} does not match the stored {stored:08x}")]
    ChecksumMismatch { stored: u32, computed: u32 },
    #[error("table file {section} cannot be decoded: {reason}")]
    Decode {
        section: &'static str,
        reason: String,
    },
    #[error("table file content is invalid: {0}")]
    Invalid(#[from] ModelError),
    #[error(
        "table is for motor `{found}`, but this drive expects `{expected}`: load the table calibrated for this motor"
    )]
    WrongMotor { expected: String, found: String },
    #[error("JSON model cannot be read: {reason}")]
    Json { reason: String },
}

impl TableFileError {
    /// The error itself, without the file it occurred in.
    pub fn kind(&self) -> &TableFileError {
        match self {
            TableFileError::InFile { error, .. } => error.kind(),
            other => other,
        }
    }

    fn in_file(self, path: &Path) -> Self {
        match self {
            e @ (TableFileError::Read { .. }
            | TableFileError::Write { .. }
            | TableFileError::InFile { .. }) => e,
            e => TableFileError::InFile {
                path: path.to_path_buf(),
                error: Box::new(e),
            },
        }
    }
}

/// The version-independent part of a table file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FileHeader {
    pub motor_id: String,
    pub created: CreationInfo,
}

/// The model content of format version 1.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PayloadV1 {
    pub parameters: ParameterSets,
    pub parameter_sigma_pct: [[ParameterSigma; 2]; 4],
    pub tables: Vec<VoltageErrorTable>,
}

/// The model content of format version 2: version 1 plus the extension and the
/// calibration channel references.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PayloadV2 {
    pub parameters: ParameterSets,
    pub parameter_sigma_pct: [[ParameterSigma; 2]; 4],
    pub tables: Vec<VoltageErrorTable>,
    pub extension: ModelExtension,
    pub channel_references: Vec<ChannelReference>,
}

/// The model content of format version 3: version 2 plus the thermal model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PayloadV3 {
    pub parameters: ParameterSets,
    pub parameter_sigma_pct: [[ParameterSigma; 2]; 4],
    pub tables: Vec<VoltageErrorTable>,
    pub extension: ModelExtension,
    pub channel_references: Vec<ChannelReference>,
    pub thermal: Option<ThermalModel>,
}

/// The model content of format version 4: version 3 plus the magnet heating rate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PayloadV4 {
    pub parameters: ParameterSets,
    pub parameter_sigma_pct: [[ParameterSigma; 2]; 4],
    pub tables: Vec<VoltageErrorTable>,
    pub extension: ModelExtension,
    pub channel_references: Vec<ChannelReference>,
    pub thermal: Option<ThermalModel>,
    pub heating_rate: Option<MagnetHeatingRate>,
}

/// Borrowed form of the current payload, so that encoding copies nothing.
#[derive(Serialize)]
struct PayloadV4Ref<'a> {
    parameters: &'a ParameterSets,
    parameter_sigma_pct: &'a [[ParameterSigma; 2]; 4],
    tables: &'a [VoltageErrorTable],
    extension: &'a ModelExtension,
    channel_references: &'a [ChannelReference],
    thermal: &'a Option<ThermalModel>,
    heating_rate: &'a Option<MagnetHeatingRate>,
}

/// A payload of any supported format version.
#[derive(Debug, Clone, PartialEq)]
pub enum Payload {
    V1(PayloadV1),
    V2(PayloadV2),
    V3(PayloadV3),
    V4(PayloadV4),
}

impl Payload {
    fn decode(version: u32, bytes: &[u8]) -> Result<Self, TableFileError> {
        match version {
            1 => decode_exact(bytes, "payload").map(Payload::V1),
            2 => decode_exact(bytes, "payload").map(Payload::V2),
            3 => decode_exact(bytes, "payload").map(Payload::V3),
            4 => decode_exact(bytes, "payload").map(Payload::V4),
            found => Err(TableFileError::UnsupportedVersion {
                found,
                supported: SUPPORTED_VERSIONS,
            }),
        }
    }

    fn into_model(self, header: FileHeader) -> CalibratedModel {
        match self {
            Payload::V1(p) => CalibratedModel {
                motor_id: header.motor_id,
                created: header.created,
                parameters: p.parameters,
                parameter_sigma_pct: p.parameter_sigma_pct,
                tables: p.tables,
                extension: ModelExtension::default(),
                channel_references: Vec::new(),
                thermal: None,
                heating_rate: None,
            },
            Payload::V2(p) => CalibratedModel {
                motor_id: header.motor_id,
                created: header.created,
                parameters: p.parameters,
                parameter_sigma_pct: p.parameter_sigma_pct,
                tables: p.tables,
                extension: p.extension,
                channel_references: p.channel_references,
                thermal: None,
                heating_rate: None,
            },
            Payload::V3(p) => CalibratedModel {
                motor_id: header.motor_id,
                created: header.created,
                parameters: p.parameters,
                parameter_sigma_pct: p.parameter_sigma_pct,
                tables: p.tables,
                extension: p.extension,
                channel_references: p.channel_references,
                thermal: p.thermal,
                heating_rate: None,
            },
            Payload::V4(p) => CalibratedModel {
                motor_id: header.motor_id,
                created: header.created,
                parameters: p.parameters,
                parameter_sigma_pct: p.parameter_sigma_pct,
                tables: p.tables,
                extension: p.extension,
                channel_references: p.channel_references,
                thermal: p.thermal,
                heating_rate: p.heating_rate,
            },
        }
    }
}

fn bincode_config() -> impl bincode::config::Config {
    bincode::config::standard().with_limit::<DECODE_LIMIT_BYTES>()
}

fn decode_exact<T: serde::de::DeserializeOwned>(
    bytes: &[u8],
    section: &'static str,
) -> Result<T, TableFileError> {
    let (value, used) =
        bincode::serde::decode_from_slice(bytes, bincode_config()).map_err(|e| {
            TableFileError::Decode {
                section,
                reason: e.to_string(),
            }
        })?;
    if used != bytes.len() {
        return Err(TableFileError::Decode {
            section,
            reason: format!(
                "{} of its {} bytes left over",
                bytes.len() - used,
                bytes.len()
            ),
        });
    }
    Ok(value)
}

fn encode<T: Serialize>(value: &T) -> Vec<u8> {
    // Encoding into a Vec fails only for types serde cannot express in bincode
    // (none here) or beyond the limit (tables are far smaller).
    bincode::serde::encode_to_vec(value, bincode_config()).unwrap_or_default()
}

fn read_u32(bytes: &[u8], at: usize) -> u32 {
    let mut b = [0u8; 4];
    if let Some(src) = bytes.get(at..at + 4) {
        b.copy_from_slice(src);
    }
    u32::from_le_bytes(b)
}

/// Checks magic, version, size and checksum; returns version, header and payload bytes.
fn split(
    bytes: &[u8],
    require_supported: bool,
) -> Result<(u32, FileHeader, &[u8]), TableFileError> {
    let magic_len = bytes.len().min(MAGIC.len());
    if bytes[..magic_len] != MAGIC[..magic_len] {
        return Err(TableFileError::BadMagic {
            found: bytes[..magic_len].to_vec(),
        });
    }
    if bytes.len() < 12 {
        return Err(TableFileError::Truncated {
            expected: 12,
            found: bytes.len(),
        });
    }
    let version = read_u32(bytes, 8);
    if require_supported && !SUPPORTED_VERSIONS.contains(&version) {
        return Err(TableFileError::UnsupportedVersion {
            found: version,
            supported: SUPPORTED_VERSIONS,
        });
    }
    if bytes.len() < PREFIX_LEN {
        return Err(TableFileError::Truncated {
            expected: PREFIX_LEN,
            found: bytes.len(),
        });
    }
    let header_len = read_u32(bytes, 12) as usize;
    let payload_len = read_u32(bytes, 16) as usize;
    let expected = PREFIX_LEN
        .checked_add(header_len)
        .and_then(|n| n.checked_add(payload_len))
        .and_then(|n| n.checked_add(CRC_LEN))
        .unwrap_or(usize::MAX);
    if bytes.len() < expected {
        return Err(TableFileError::Truncated {
            expected,
            found: bytes.len(),
        });
    }
    if bytes.len() > expected {
        return Err(TableFileError::TrailingData {
            expected,
            found: bytes.len(),
        });
    }
    let body_end = expected - CRC_LEN;
    let stored = read_u32(bytes, body_end);
    let computed = crc32fast::hash(&bytes[..body_end]);
    if stored != computed {
        return Err(TableFileError::ChecksumMismatch { stored, computed });
    }
    let header_bytes = &bytes[PREFIX_LEN..PREFIX_LEN + header_len];
    let header: FileHeader = decode_exact(header_bytes, "header")?;
    Ok((version, header, &bytes[PREFIX_LEN + header_len..body_end]))
}

/// Version and header of a table file, without decoding the payload (works for
/// versions this build cannot read, as long as the file is intact).
pub fn read_header(bytes: &[u8]) -> Result<(u32, FileHeader), TableFileError> {
    split(bytes, false).map(|(version, header, _)| (version, header))
}

impl CalibratedModel {
    /// Decodes and validates a table file's bytes.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, TableFileError> {
        let (version, header, payload) = split(bytes, true)?;
        let model = Payload::decode(version, payload)?.into_model(header);
        model.validate()?;
        Ok(model)
    }

    /// Encodes in the current format version. Does not validate: [`CalibratedModel::save`]
    /// does, and [`CalibratedModel::from_bytes`] refuses invalid content anyway.
    pub fn to_bytes(&self) -> Vec<u8> {
        let header = encode(&FileHeader {
            motor_id: self.motor_id.clone(),
            created: self.created.clone(),
        });
        let payload = encode(&PayloadV4Ref {
            parameters: &self.parameters,
            parameter_sigma_pct: &self.parameter_sigma_pct,
            tables: &self.tables,
            extension: &self.extension,
            channel_references: &self.channel_references,
            thermal: &self.thermal,
            heating_rate: &self.heating_rate,
        });
        let mut out = Vec::with_capacity(PREFIX_LEN + header.len() + payload.len() + CRC_LEN);
        out.extend_from_slice(&MAGIC);
        out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        out.extend_from_slice(&(header.len() as u32).to_le_bytes());
        out.extend_from_slice(&(payload.len() as u32).to_le_bytes());
        out.extend_from_slice(&header);
        out.extend_from_slice(&payload);
        let crc = crc32fast::hash(&out);
        out.extend_from_slice(&crc.to_le_bytes());
        out
    }

    /// Reads a table file; every error names the path.
    pub fn load(path: &Path) -> Result<Self, TableFileError> {
        let bytes = std::fs::read(path).map_err(|source| TableFileError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_bytes(&bytes).map_err(|e| e.in_file(path))
    }

    /// Validates, then writes atomically (a temporary file next to `path`, renamed), so
    /// a reader never sees half a table.
    pub fn save(&self, path: &Path) -> Result<(), TableFileError> {
        self.validate()
            .map_err(|e| TableFileError::from(e).in_file(path))?;
        let mut tmp_name = path.file_name().unwrap_or_default().to_os_string();
        tmp_name.push(".tmp");
        let tmp = path.with_file_name(tmp_name);
        let write_err = |source| TableFileError::Write {
            path: path.to_path_buf(),
            source,
        };
        std::fs::write(&tmp, self.to_bytes()).map_err(write_err)?;
        std::fs::rename(&tmp, path).map_err(|source| {
            let _ = std::fs::remove_file(&tmp);
            write_err(source)
        })
    }

    /// Human-readable export (pretty JSON with the format version); read it back with
    /// [`CalibratedModel::from_json`].
    pub fn to_json(&self) -> String {
        let export = JsonExport {
            format: JSON_FORMAT_NAME.to_string(),
            format_version: FORMAT_VERSION,
            model: self.clone(),
        };
        serde_json::to_string_pretty(&export).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
    }

    /// Reads the [`CalibratedModel::to_json`] export and validates it.
    pub fn from_json(text: &str) -> Result<Self, TableFileError> {
        let export: JsonExport = serde_json::from_str(text).map_err(|e| TableFileError::Json {
            reason: e.to_string(),
        })?;
        if export.format != JSON_FORMAT_NAME {
            return Err(TableFileError::Json {
                reason: format!(
                    "`format` is {:?}, expected {JSON_FORMAT_NAME:?}",
                    export.format
                ),
            });
        }
        // Version 1 exports lack the extension fields, which default to empty.
        if !SUPPORTED_VERSIONS.contains(&export.format_version) {
            return Err(TableFileError::UnsupportedVersion {
                found: export.format_version,
                supported: SUPPORTED_VERSIONS,
            });
        }
        export.model.validate()?;
        Ok(export.model)
    }

    /// Refuses a model made for another motor.
    pub fn check_motor(&self, expected_motor_id: &str) -> Result<(), TableFileError> {
        if self.motor_id == expected_motor_id {
            Ok(())
        } else {
            Err(TableFileError::WrongMotor {
                expected: expected_motor_id.to_string(),
                found: self.motor_id.clone(),
            })
        }
    }
}

const JSON_FORMAT_NAME: &str = "pmtemp-table";

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct JsonExport {
    format: String,
    format_version: u32,
    model: CalibratedModel,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::MotorParameters;

    fn model() -> CalibratedModel {
        CalibratedModel::from_design("motor-A", MotorParameters::PAPER_75KW, &[30.0, 70.0]).unwrap()
    }

    #[test]
    fn round_trip_and_header() {
        let m = model();
        let bytes = m.to_bytes();
        assert_eq!(&bytes[..8], b"PMTEMPT\0");
        assert_eq!(CalibratedModel::from_bytes(&bytes).unwrap(), m);
        let (version, header) = read_header(&bytes).unwrap();
        assert_eq!(version, FORMAT_VERSION);
        assert_eq!(header.motor_id, "motor-A");
        assert_eq!(CalibratedModel::from_json(&m.to_json()).unwrap(), m);
    }

    #[test]
    fn in_file_keeps_the_kind() {
        let e = TableFileError::ChecksumMismatch {
            stored: 1,
            computed: 2,
        }
        .in_file(Path::new("/x/t.pmtt"));
        assert!(
            e.to_string().starts_with("table file /x/t.pmtt: corrupted"),
            "{e}"
        );
        assert!(matches!(e.kind(), TableFileError::ChecksumMismatch { .. }));
    }
}
