//! As `recording_pmrec`, with every CRC rewritten to match, so that inputs reach the
//! header parser, the column plan and the per-block value checks.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pmtemp_recording::binary::read_binary;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let mut file = data.to_vec();
    pmtemp_fuzz::fix_pmrec_crcs(&mut file);
    for opts in pmtemp_fuzz::read_option_sets() {
        if let Ok(rec) = read_binary(file.as_slice(), Path::new("fuzz.pmrec"), &opts) {
            assert!(rec.check_lengths().is_ok(), "ragged recording accepted");
        }
    }
});
