//! The C header's flag bits are the estimator's: every name of `flags::FLAG_NAMES` is a
//! `PMTEMP_FLAG_<NAME>` define with the same bit, and the header has no other.

use pmtemp_shared::flags::FLAG_NAMES;

/// `(name, bit)` of every `#define PMTEMP_FLAG_NAME (1u << n)` in the header.
fn header_flags() -> Vec<(String, u32)> {
    let header = include_str!("../include/pmtemp_client.h");
    header
        .lines()
        .filter_map(|line| {
            let rest = line.strip_prefix("#define PMTEMP_FLAG_")?;
            let (name, value) = rest.split_once(' ')?;
            let shift = value.trim().strip_prefix("(1u << ")?.strip_suffix(')')?;
            Some((name.to_string(), 1u32 << shift.parse::<u32>().ok()?))
        })
        .collect()
}

#[test]
fn the_header_defines_every_flag_bit_with_its_name() {
    let header = header_flags();
    let expected: Vec<(String, u32)> = FLAG_NAMES
        .iter()
        .map(|(bit, name)| (name.to_string(), *bit))
        .collect();
    assert_eq!(
        header, expected,
        "client/include/pmtemp_client.h flag defines"
    );
}
