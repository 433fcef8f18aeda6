//! Arbitrary bytes as a `.pmrec` binary recording, read with each option set.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pmtemp_recording::binary::read_binary;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    for opts in pmtemp_fuzz::read_option_sets() {
        if let Ok(rec) = read_binary(data, Path::new("fuzz.pmrec"), &opts) {
            assert!(rec.check_lengths().is_ok(), "ragged recording accepted");
        }
    }
});
