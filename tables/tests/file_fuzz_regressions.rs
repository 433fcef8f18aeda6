//! The table-file reader never panics on bad bytes: arbitrary input, a real file damaged
//! at random (with the checksum left as it was, and repaired so that the damage reaches
//! the decoder and `validate`), and arbitrary header and payload bytes in a correct
//! envelope. Runs in CI; the cargo-fuzz targets in `fuzz/` search the same space for
//! longer, and what they find is pinned below as a regression case.

use pmtemp_tables::CalibratedModel;
use pmtemp_tables::file::{FORMAT_VERSION, MAGIC};
use proptest::prelude::*;

/// A file of the current format (version 4, with an extension, a thermal model and a heating rate), so that the envelope
/// cases reach the current decoder.
const FIXTURE: &[u8] = include_bytes!("data/v4_fixture.pmtt");
/// The format 1 file, which must keep loading and must not panic when damaged either.
const FIXTURE_V1: &[u8] = include_bytes!("data/v1_fixture.pmtt");

/// Whatever `from_bytes` accepts must be a model that writes and reads back.
fn read(bytes: &[u8]) {
    if let Ok(model) = CalibratedModel::from_bytes(bytes) {
        let again = CalibratedModel::from_bytes(&model.to_bytes());
        assert!(again.is_ok(), "accepted model does not reload: {again:?}");
    }
}

/// A file with a correct envelope around `header` and `payload`.
fn envelope(header: &[u8], payload: &[u8]) -> Vec<u8> {
    let mut out = MAGIC.to_vec();
    out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    out.extend_from_slice(&(header.len() as u32).to_le_bytes());
    out.extend_from_slice(&(payload.len() as u32).to_le_bytes());
    out.extend_from_slice(header);
    out.extend_from_slice(payload);
    let crc = crc32fast::hash(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    out
}

/// Header and payload of the fixture.
fn fixture_parts() -> (Vec<u8>, Vec<u8>) {
    let u32_at = |at: usize| u32::from_le_bytes(FIXTURE[at..at + 4].try_into().unwrap()) as usize;
    let (h, p) = (u32_at(12), u32_at(16));
    (
        FIXTURE[20..20 + h].to_vec(),
        FIXTURE[20 + h..20 + h + p].to_vec(),
    )
}

fn damage(mut b: Vec<u8>, overwrites: &[(usize, u8)], cut: Option<usize>) -> Vec<u8> {
    for &(at, v) in overwrites {
        let n = b.len();
        if n > 0 {
            b[at % n] = v;
        }
    }
    if let Some(c) = cut {
        b.truncate(c % (b.len() + 1));
    }
    b
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..2048)) {
        read(&bytes);
    }

    #[test]
    fn arbitrary_bytes_after_the_magic_never_panic(
        tail in prop::collection::vec(any::<u8>(), 0..256),
    ) {
        let mut b = MAGIC.to_vec();
        b.extend_from_slice(&tail);
        read(&b);
    }

    #[test]
    fn a_damaged_file_never_panics(
        overwrites in prop::collection::vec((any::<usize>(), any::<u8>()), 1..8),
        cut in prop::option::of(any::<usize>()),
    ) {
        read(&damage(FIXTURE.to_vec(), &overwrites, cut));
    }

    #[test]
    fn a_damaged_v1_file_never_panics(
        overwrites in prop::collection::vec((any::<usize>(), any::<u8>()), 1..8),
        cut in prop::option::of(any::<usize>()),
    ) {
        read(&damage(FIXTURE_V1.to_vec(), &overwrites, cut));
    }

    #[test]
    fn damaged_content_behind_a_repaired_checksum_never_panics(
        header_damage in prop::collection::vec((any::<usize>(), any::<u8>()), 0..4),
        payload_damage in prop::collection::vec((any::<usize>(), any::<u8>()), 0..8),
        header_cut in prop::option::of(any::<usize>()),
        payload_cut in prop::option::of(any::<usize>()),
    ) {
        let (h, p) = fixture_parts();
        read(&envelope(
            &damage(h, &header_damage, header_cut),
            &damage(p, &payload_damage, payload_cut),
        ));
    }

    #[test]
    fn arbitrary_header_and_payload_never_panic(
        header in prop::collection::vec(any::<u8>(), 0..128),
        payload in prop::collection::vec(any::<u8>(), 0..1024),
    ) {
        read(&envelope(&header, &payload));
    }
}

#[test]
fn the_envelope_helper_rebuilds_the_fixture() {
    // The repaired-checksum cases above exercise the decoder only if `envelope` builds
    // files the reader takes.
    let (h, p) = fixture_parts();
    assert_eq!(envelope(&h, &p), FIXTURE);
    assert!(CalibratedModel::from_bytes(&envelope(&h, &p)).is_ok());
}
