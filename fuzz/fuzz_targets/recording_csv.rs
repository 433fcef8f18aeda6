//! Arbitrary bytes as a CSV recording, read with each option set: a recording or an
//! error, never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pmtemp_recording::csv_io::read_csv;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    for opts in pmtemp_fuzz::read_option_sets() {
        if let Ok(rec) = read_csv(data, Path::new("fuzz.csv"), &opts) {
            assert!(rec.check_lengths().is_ok(), "ragged recording accepted");
        }
    }
});
