//! The table file: round trip, and refusal (with the right reason) of truncated,
//! corrupted, wrong-version, wrong-motor and invalid files.

mod common;

use pmtemp_tables::extension::{ChannelReference, ExtensionTerm, ModelExtension, Multiplier};
use pmtemp_tables::file::{FORMAT_VERSION, MAGIC, read_header};
use pmtemp_tables::model::{ModelError, ParameterSigma};
use pmtemp_tables::{
    Axis, CalibratedModel, CreationInfo, InverterModel, MotorParameters, ParameterSets,
    TableFileError, VoltageErrorTable,
};
use std::path::Path;

/// A small deterministic model whose v1 encoding is pinned in `tests/data/`.
fn fixture_model() -> CalibratedModel {
    // Literal values, not PAPER_75KW: the fixture must not depend on other constants.
    let p = MotorParameters {
        pole_pairs: 4,
        t0_c: 20.0,
        flux_wb: 0.0677,
        beta_per_k: -0.001_034,
        ld_h: 1.278e-4,
        lq_h: 3.0e-4,
        ra_ohm: 7.96e-3,
    };
    let mut sets = ParameterSets::uniform(p, 2.5, 55.0);
    sets.sets[2][1].ra_ohm = 9.5e-3;
    sets.sets[0][0].ld_h = 1.4e-4;
    let table = |t_c: f64, offset: f64| {
        let t = VoltageErrorTable::from_fn(
            t_c,
            Axis::new(vec![400.0, 1200.0]).unwrap(),
            Axis::new(vec![-200.0, -100.0, 0.0]).unwrap(),
            Axis::new(vec![-150.0, 150.0]).unwrap(),
            InverterModel {
                v_sat_v: 4.5,
                i_knee_a: 7.0,
                r_device_ohm: 1.25e-3,
            },
            |w, d, q| offset + 1e-4 * w - 2e-3 * d + 1e-3 * q,
        )
        .unwrap();
        let mut extrapolated = vec![false; 12];
        extrapolated[11] = true;
        t.with_quality(extrapolated, (0..12).collect(), 0.0625)
            .unwrap()
    };
    CalibratedModel {
        motor_id: "PM75-0001".into(),
        created: CreationInfo {
            tool_version: "pmtemp 0.1.0".into(),
            created_unix_s: 1_750_000_000,
            source: "bench run 7, files a.csv b.csv".into(),
        },
        parameters: sets,
        parameter_sigma_pct: [[ParameterSigma {
            flux_pct: 0.5,
            beta_pct: 2.0,
            ld_pct: 4.0,
            ra_pct: 8.0,
        }; 2]; 4],
        tables: vec![table(30.0, 0.25), table(70.0, -0.5)],
        extension: ModelExtension::default(),
        channel_references: Vec::new(),
        thermal: None,
        heating_rate: None,
    }
}

/// The fixture model with what format 2 adds: an extension and channel references.
fn fixture_model_v2() -> CalibratedModel {
    let mut m = fixture_model();
    m.extension = ModelExtension {
        terms: vec![
            ExtensionTerm {
                effect: "dead_time_vdc".into(),
                channel: Some("vdc_v".into()),
                reference: vec![350.0],
                multiplier: Multiplier::DeadTimeDvq,
                coefficient: 2.25e-3,
            },
            ExtensionTerm {
                effect: "ra_winding".into(),
                channel: Some("t_winding_c".into()),
                reference: vec![31.0, 70.5],
                multiplier: Multiplier::Iq,
                coefficient: 3.1e-5,
            },
        ],
    };
    m.channel_references = vec![ChannelReference {
        channel: "t_winding_c".into(),
        per_table: vec![31.0, 70.5],
    }];
    m
}

fn fixture_path() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/v1_fixture.pmtt")
}

fn fixture_v2_path() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/v2_fixture.pmtt")
}

fn fixture_v3_path() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/v3_fixture.pmtt")
}

fn fixture_v4_path() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/v4_fixture.pmtt")
}

fn fixture_model_v4() -> CalibratedModel {
    let mut m = fixture_model_v3();
    m.heating_rate = Some(pmtemp_tables::thermal::MagnetHeatingRate {
        rms_k_per_s: 1.25,
        pairs: 1840,
    });
    m
}

fn fixture_model_v3() -> CalibratedModel {
    use pmtemp_tables::thermal::{
        MagnetNode, ThermalDynamics, ThermalFit, ThermalModel, WindingNode,
    };
    let mut m = fixture_model_v2();
    m.thermal = Some(ThermalModel {
        dynamics: ThermalDynamics {
            speed_ref_rad_s: 1508.0,
            current_ref_a: 250.0,
            magnet: MagnetNode {
                to_winding_per_s: 6.7e-4,
                to_coolant_per_s: 4.4e-4,
                speed_sq_k_per_s: 0.021,
                speed_sq_current_sq_k_per_s: 0.049,
                offset_k_per_s: -0.0021,
            },
            winding: WindingNode {
                to_magnet_per_s: 1.0e-3,
                to_coolant_per_s: 7.5e-3,
                current_sq_k_per_s: 0.21,
                speed_k_per_s: 0.044,
                offset_k_per_s: 0.0,
            },
            reference_coolant_c: 45.0,
        },
        magnet_process_noise_k2_per_s: 0.004,
        winding_process_noise_k2_per_s: 0.02,
        fit: ThermalFit {
            blocks: 2400,
            block_s: 1.0,
            magnet_rate_rms_k_per_s: 0.001,
            winding_rate_rms_k_per_s: 0.003,
            magnet_free_run_rms_c: vec![(10.0, 0.05), (60.0, 0.3)],
            winding_free_run_rms_c: vec![(10.0, 0.1), (60.0, 0.8)],
        },
    });
    m
}

/// Equality without dumping two whole models on failure.
fn assert_same(a: &CalibratedModel, b: &CalibratedModel, what: &str) {
    assert!(a == b, "{what}: models differ");
}

#[test]
fn round_trip_bytes_file_and_json() {
    let m = common::two_table_model();
    let bytes = m.to_bytes();
    assert_same(&CalibratedModel::from_bytes(&bytes).unwrap(), &m, "bytes");
    let dir = std::env::temp_dir().join(format!("pmtemp-tables-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("model.pmtt");
    m.save(&path).unwrap();
    assert_same(&CalibratedModel::load(&path).unwrap(), &m, "file");
    assert!(!dir.join("model.pmtt.tmp").exists());
    let json = m.to_json();
    assert!(json.contains("\"format_version\": 4") && json.contains("test-motor-75kW"));
    assert_same(&CalibratedModel::from_json(&json).unwrap(), &m, "json");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn every_truncation_is_refused_as_truncated() {
    let bytes = fixture_model().to_bytes();
    for len in 0..bytes.len() {
        let err = CalibratedModel::from_bytes(&bytes[..len]).unwrap_err();
        match err {
            TableFileError::Truncated { expected, found } => {
                assert_eq!(found, len);
                assert!(expected > len);
                if len >= 20 {
                    assert_eq!(
                        expected,
                        bytes.len(),
                        "the full size is known from the prefix"
                    );
                }
            }
            other => panic!("length {len}: {other}"),
        }
    }
    let msg = CalibratedModel::from_bytes(&bytes[..100])
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("truncated") && msg.contains(&bytes.len().to_string()),
        "{msg}"
    );
}

#[test]
fn every_single_byte_corruption_is_refused() {
    let bytes = fixture_model().to_bytes();
    for pos in 0..bytes.len() {
        for flip in [0x01u8, 0x80, 0xff] {
            let mut bad = bytes.clone();
            bad[pos] ^= flip;
            let err = CalibratedModel::from_bytes(&bad).unwrap_err();
            let ok = matches!(
                (pos, &err),
                (0..8, TableFileError::BadMagic { .. })
                    // A flip to another supported version is caught by the checksum.
                    | (
                        8..12,
                        TableFileError::UnsupportedVersion { .. }
                            | TableFileError::ChecksumMismatch { .. }
                    )
                    | (
                        12..20,
                        TableFileError::Truncated { .. } | TableFileError::TrailingData { .. }
                    )
                    | (20.., TableFileError::ChecksumMismatch { .. })
            );
            assert!(ok, "byte {pos} ^ {flip:#x}: unexpected {err}");
        }
    }
}

#[test]
fn trailing_data_bad_magic_and_version_say_so() {
    let mut bytes = fixture_model().to_bytes();
    bytes.push(0);
    let e = CalibratedModel::from_bytes(&bytes).unwrap_err();
    assert!(matches!(e, TableFileError::TrailingData { .. }), "{e}");
    let e = CalibratedModel::from_bytes(b"time_s,id_a,iq_a\n0,1,2\n").unwrap_err();
    assert!(e.to_string().starts_with("not a pmtemp table file"), "{e}");

    let mut v4 = fixture_model().to_bytes();
    v4[8..12].copy_from_slice(&5u32.to_le_bytes());
    let n = v4.len();
    let crc = crc32fast::hash(&v4[..n - 4]);
    v4[n - 4..].copy_from_slice(&crc.to_le_bytes());
    let e = CalibratedModel::from_bytes(&v4).unwrap_err();
    assert!(
        matches!(
            e,
            TableFileError::UnsupportedVersion {
                found: 5,
                supported: &[1, 2, 3, 4]
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("version 5"), "{e}");
    // The header of an intact file of another version is still readable.
    let (version, header) = read_header(&v4).unwrap();
    assert_eq!((version, header.motor_id.as_str()), (5, "PM75-0001"));
}

#[test]
fn invalid_content_with_a_valid_checksum_is_refused() {
    let mut m = fixture_model();
    m.tables[1].calibration_temp_c = 20.0;
    let e = CalibratedModel::from_bytes(&m.to_bytes()).unwrap_err();
    assert!(
        matches!(
            e,
            TableFileError::Invalid(ModelError::TableOrder { index: 1, .. })
        ),
        "{e}"
    );
    let mut m = fixture_model();
    m.tables[0].residual_v.pop();
    let e = CalibratedModel::from_bytes(&m.to_bytes()).unwrap_err();
    assert!(e.to_string().contains("residual_v"), "{e}");
    let mut m = fixture_model();
    m.tables[0].residual_v[3] = f64::NAN;
    assert!(matches!(
        CalibratedModel::from_bytes(&m.to_bytes()),
        Err(TableFileError::Invalid(_))
    ));
    let mut m = fixture_model();
    m.parameters.sets[1][0].beta_per_k = 0.001;
    let e = CalibratedModel::from_bytes(&m.to_bytes()).unwrap_err();
    assert!(e.to_string().contains("beta_per_k"), "{e}");
    // save refuses to write it, naming the file.
    let path = std::env::temp_dir().join(format!("pmtemp-invalid-{}.pmtt", std::process::id()));
    let e = m.save(&path).unwrap_err();
    assert!(e.to_string().contains(&path.display().to_string()), "{e}");
    assert!(!path.exists());
}

#[test]
fn wrong_motor_names_both() {
    let m = fixture_model();
    m.check_motor("PM75-0001").unwrap();
    let e = m.check_motor("PM75-0002").unwrap_err();
    assert!(
        matches!(&e, TableFileError::WrongMotor { expected, found } if expected == "PM75-0002" && found == "PM75-0001")
    );
    assert!(e.to_string().contains("PM75-0002") && e.to_string().contains("PM75-0001"));
}

#[test]
fn load_errors_name_the_path() {
    let missing = Path::new("/nonexistent/dir/table.pmtt");
    let e = CalibratedModel::load(missing).unwrap_err();
    assert!(
        matches!(e, TableFileError::Read { .. })
            && e.to_string().contains("/nonexistent/dir/table.pmtt"),
        "{e}"
    );
    let path = std::env::temp_dir().join(format!("pmtemp-corrupt-{}.pmtt", std::process::id()));
    let mut bytes = fixture_model().to_bytes();
    bytes[40] ^= 0x10;
    std::fs::write(&path, &bytes).unwrap();
    let e = CalibratedModel::load(&path).unwrap_err();
    std::fs::remove_file(&path).unwrap();
    assert!(
        e.to_string().contains(&path.display().to_string()) && e.to_string().contains("corrupted"),
        "{e}"
    );
    assert!(matches!(e.kind(), TableFileError::ChecksumMismatch { .. }));
}

#[test]
fn json_export_is_checked_too() {
    let m = fixture_model();
    let json = m
        .to_json()
        .replace("\"format_version\": 4", "\"format_version\": 9");
    assert!(matches!(
        CalibratedModel::from_json(&json),
        Err(TableFileError::UnsupportedVersion { found: 9, .. })
    ));
    let e = CalibratedModel::from_json("{\"format\": \"other\"}").unwrap_err();
    assert!(matches!(e, TableFileError::Json { .. }));
}

/// Files written by format version 1 must keep loading: this file was written once by
/// the format-1 build and is checked in. If this fails after a change to the model
/// types, the v1 layout changed: freeze it in `file.rs` instead (see its docs).
#[test]
fn v1_fixture_still_loads() {
    let bytes = std::fs::read(fixture_path()).expect("tests/data/v1_fixture.pmtt is checked in");
    assert_eq!(&bytes[..8], &MAGIC);
    assert_eq!(u32::from_le_bytes(bytes[8..12].try_into().unwrap()), 1);
    let m = CalibratedModel::from_bytes(&bytes).unwrap();
    // A version 1 file has no extension and no channel references.
    assert!(m.extension.is_empty() && m.channel_references.is_empty());
    assert_same(&m, &fixture_model(), "v1 fixture");
    // Re-saved, it is a version 4 file with the same content.
    let again = m.to_bytes();
    assert_eq!(u32::from_le_bytes(again[8..12].try_into().unwrap()), 4);
    assert_same(
        &CalibratedModel::from_bytes(&again).unwrap(),
        &m,
        "v1 re-saved as v4",
    );
}

/// Same for format 2, with an extension and channel references.
#[test]
fn v2_fixture_still_loads() {
    let bytes = std::fs::read(fixture_v2_path()).expect("tests/data/v2_fixture.pmtt is checked in");
    assert_eq!(u32::from_le_bytes(bytes[8..12].try_into().unwrap()), 2);
    assert_same(
        &CalibratedModel::from_bytes(&bytes).unwrap(),
        &fixture_model_v2(),
        "v2 fixture",
    );
    assert!(
        CalibratedModel::from_bytes(&bytes)
            .unwrap()
            .thermal
            .is_none()
    );
}

/// Same for format 3, with a thermal model.
#[test]
fn v3_fixture_still_loads() {
    let bytes = std::fs::read(fixture_v3_path()).expect("tests/data/v3_fixture.pmtt is checked in");
    assert_eq!(u32::from_le_bytes(bytes[8..12].try_into().unwrap()), 3);
    assert_same(
        &CalibratedModel::from_bytes(&bytes).unwrap(),
        &fixture_model_v3(),
        "v3 fixture",
    );
    assert!(
        CalibratedModel::from_bytes(&bytes)
            .unwrap()
            .heating_rate
            .is_none()
    );
    assert_same(
        &CalibratedModel::from_json(&fixture_model_v3().to_json()).unwrap(),
        &fixture_model_v3(),
        "v3 json",
    );
}

/// Same for format 4, with the magnet heating rate of calibration.
#[test]
fn v4_fixture_still_loads() {
    let bytes = std::fs::read(fixture_v4_path()).expect("tests/data/v4_fixture.pmtt is checked in");
    assert_eq!(u32::from_le_bytes(bytes[8..12].try_into().unwrap()), 4);
    assert_same(
        &CalibratedModel::from_bytes(&bytes).unwrap(),
        &fixture_model_v4(),
        "v4 fixture",
    );
    assert_eq!(
        FORMAT_VERSION, 4,
        "a new version must keep the tests for v1 to v4 and add its own fixture"
    );
    assert_same(
        &CalibratedModel::from_json(&fixture_model_v4().to_json()).unwrap(),
        &fixture_model_v4(),
        "v4 json",
    );
}

#[test]
fn an_invalid_thermal_model_is_refused_with_its_field() {
    let mut m = fixture_model_v3();
    if let Some(t) = m.thermal.as_mut() {
        t.dynamics.magnet.to_coolant_per_s = -1.0;
    }
    let text = CalibratedModel::from_bytes(&m.to_bytes())
        .unwrap_err()
        .to_string();
    assert!(text.contains("magnet.to_coolant_per_s"), "{text}");
}

#[test]
fn an_invalid_extension_is_refused_with_its_term() {
    let mut m = fixture_model_v2();
    m.extension.terms[1].reference = vec![1.0, 2.0, 3.0];
    let e = CalibratedModel::from_bytes(&m.to_bytes()).unwrap_err();
    let text = e.to_string();
    assert!(
        text.contains("ra_winding") && text.contains("3 references"),
        "{text}"
    );
    let mut m = fixture_model_v2();
    m.extension.terms[0].channel = Some("t_magnet_c".into());
    assert!(
        m.validate()
            .unwrap_err()
            .to_string()
            .contains("thermocouple")
    );
}

/// Regenerates the v4 fixture: `cargo test -p pmtemp-tables --test file_format --
/// --ignored`. Only for a deliberate new fixture; never to make a loading test pass.
/// (The v1 to v3 fixtures can no longer be written: this build writes version 4.)
#[test]
#[ignore]
fn write_v4_fixture() {
    let path = fixture_v4_path();
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    std::fs::write(&path, fixture_model_v4().to_bytes()).unwrap();
}
