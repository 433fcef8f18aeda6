//! Header and payload bytes inside a correct envelope (magic, version, lengths, CRC), so
//! that every input reaches the bincode decoders and `CalibratedModel::validate`.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pmtemp_tables::CalibratedModel;

fuzz_target!(|data: &[u8]| {
    let file = pmtemp_fuzz::table_envelope(data);
    if let Ok(model) = CalibratedModel::from_bytes(&file) {
        let again = CalibratedModel::from_bytes(&model.to_bytes());
        assert!(again.is_ok(), "accepted model does not reload: {again:?}");
    }
});
