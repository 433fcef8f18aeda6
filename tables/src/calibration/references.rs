//! Channel references: the mean of every recorded channel that is not the operating
//! point itself, over the steady segments each voltage-error table was built from.
//!
//! They say under which conditions (heatsink temperature, switching frequency, DC
//! link, ...) each table is right. A model extension added later by diagnosis is
//! centred on them, so its terms vanish where the tables were measured instead of
//! being shifted by a fitted offset (`CalibratedModel::channel_references`).

use super::segments::{Segment, SegmentReport};
use crate::extension::{ChannelReference, MAX_NAME_LEN};
use crate::recording::names;

/// Channels that are the operating point itself or not physical inputs: no reference,
/// and never the cause of a residual.
pub const OPERATING_POINT_CHANNELS: &[&str] = &[
    names::T_S,
    names::T_MAGNET_C,
    names::THETA_E_RAD,
    names::ID_A,
    names::IQ_A,
    names::ID_REF_A,
    names::IQ_REF_A,
    names::VQ_REF_V,
    names::OMEGA_E_RAD_S,
    names::SPEED_RPM,
];

/// Channel references of a calibration: for every channel that is not the operating
/// point itself, its mean over the segments each table was built from. `items` are
/// (table, segment report, segment) of those segments. A channel missing from one of
/// them, not finite in one, with a name a table file cannot hold, or a table without
/// segments, gives no reference for that channel.
pub fn calibration_references(
    items: &[(usize, &SegmentReport, &Segment)],
    tables: usize,
) -> Vec<ChannelReference> {
    let mut names_seen: Vec<&str> = Vec::new();
    for (_, report, _) in items {
        for n in &report.channel_names {
            if !OPERATING_POINT_CHANNELS.contains(&n.as_str()) && !names_seen.contains(&n.as_str())
            {
                names_seen.push(n);
            }
        }
    }
    let mut out = Vec::new();
    'channel: for name in names_seen {
        if name.is_empty() || name.len() > MAX_NAME_LEN {
            continue;
        }
        let mut sum = vec![0.0; tables];
        let mut count = vec![0usize; tables];
        for (k, report, seg) in items {
            let Some(i) = report.channel_index(name) else {
                continue 'channel;
            };
            let v = seg.means.get(i).copied().unwrap_or(f64::NAN);
            if *k >= tables || !v.is_finite() {
                continue 'channel;
            }
            sum[*k] += v;
            count[*k] += 1;
        }
        if count.contains(&0) {
            continue;
        }
        out.push(ChannelReference {
            channel: name.to_string(),
            per_table: sum.iter().zip(&count).map(|(s, n)| s / *n as f64).collect(),
        });
    }
    out
}
