//! Arbitrary bytes as a table file: `CalibratedModel::from_bytes` must return a model or
//! an error, never panic, hang or allocate without bound.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pmtemp_tables::CalibratedModel;

fuzz_target!(|data: &[u8]| {
    if let Ok(model) = CalibratedModel::from_bytes(data) {
        // Whatever was accepted must survive its own round trip.
        let again = CalibratedModel::from_bytes(&model.to_bytes());
        assert!(again.is_ok(), "accepted model does not reload: {again:?}");
    }
});
