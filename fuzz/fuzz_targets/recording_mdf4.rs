//! Arbitrary bytes as an MDF4 recording, read with each option set: a recording or an
//! error, never a panic (nor an allocation beyond what the file can hold). Seed the
//! corpus with `recording/tests/fixtures/*.mf4`.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pmtemp_recording::mdf_io::read_mdf;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    for opts in pmtemp_fuzz::read_option_sets() {
        if let Ok(rec) = read_mdf(data.to_vec(), Path::new("fuzz.mf4"), &opts) {
            assert!(rec.check_lengths().is_ok(), "ragged recording accepted");
        }
    }
});
