//! Arbitrary bytes as a Parquet recording, read with each option set: a recording or an
//! error, never a panic. Seed the corpus with `recording/tests/fixtures/*.parquet`.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pmtemp_recording::ParquetReader;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    for opts in pmtemp_fuzz::read_option_sets() {
        let bytes = bytes::Bytes::copy_from_slice(data);
        if let Ok(mut r) = ParquetReader::new(bytes, Path::new("fuzz.parquet"), &opts) {
            while let Ok(Some(rec)) = r.next_chunk(1 << 16) {
                assert!(rec.check_lengths().is_ok(), "ragged recording accepted");
            }
        }
    }
});
