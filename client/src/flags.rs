//! Human- and machine-readable names of [`pmtemp_shared::flags`] bits (defined in
//! `pmtemp-shared` so that every tool prints them alike).

pub use pmtemp_shared::flags::{FLAG_NAMES, FlagNames};

#[cfg(test)]
mod tests {
    use super::*;
    use pmtemp_shared::flags;

    #[test]
    fn names_are_joined_in_bit_order() {
        assert_eq!(FlagNames(0).to_string(), "none");
        assert_eq!(FlagNames(flags::VALID).to_string(), "VALID");
        assert_eq!(
            FlagNames(flags::SETTLING | flags::LOW_SPEED).to_string(),
            "LOW_SPEED|SETTLING"
        );
        assert_eq!(
            FlagNames(flags::VALID | 1 << 12).to_string(),
            "VALID|0x1000"
        );
        assert_eq!(FlagNames(1 << 31).to_string(), "0x80000000");
    }

    #[test]
    fn every_named_bit_is_distinct() {
        let mut seen = 0u32;
        for (bit, _) in FLAG_NAMES {
            assert_eq!(bit.count_ones(), 1);
            assert_eq!(seen & bit, 0);
            seen |= bit;
        }
    }
}
