//! A protection task under an account of its own, for `tests/tests/consumer_group.rs`:
//! reads drive 0 of the namespace given as its argument from the consumer group's board
//! (`pmtemp_client::BoardReader`), prints `EST seq=… sample_seq=… flags=… t_c=… sigma_c=…`
//! for each of COUNT fresh estimates (floats as Rust prints them: they round-trip) and one
//! `STATUS state=…` line of a status that has seen samples, then exits 0; prints `ERROR <message>` and exits 2 when the
//! board cannot be opened, 3 when COUNT fresh estimates do not arrive in 20 s.

use pmtemp_client::BoardReader;
use std::time::{Duration, Instant};

fn main() {
    let mut args = std::env::args().skip(1);
    let namespace = args.next().expect("usage: NAMESPACE COUNT");
    let count: usize = args.next().expect("COUNT").parse().expect("COUNT");
    let mut reader = match BoardReader::open(&namespace, 0, Duration::from_millis(500)) {
        Ok(r) => r,
        Err(e) => {
            println!("ERROR {e}");
            std::process::exit(2);
        }
    };
    let start = Instant::now();
    let mut last_seq = None;
    let mut printed = 0;
    while printed < count {
        if start.elapsed() > Duration::from_secs(20) {
            println!("TIMEOUT after {printed} fresh estimates");
            std::process::exit(3);
        }
        let reading = reader.latest();
        if let Some(e) = reading.estimate().filter(|_| reading.is_fresh())
            && last_seq != Some(e.sequence)
        {
            last_seq = Some(e.sequence);
            println!(
                "EST seq={} sample_seq={} flags={} t_c={} sigma_c={}",
                e.sequence, e.sample_sequence, e.flags, e.t_magnet_filtered_c, e.uncertainty_c
            );
            printed += 1;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    // The first status can be the one from before the first sample (a status period is
    // longer than 30 estimates take): wait for one that has seen samples.
    loop {
        match reader.status() {
            Some(s) if s.samples_in > 0 => {
                println!("STATUS state={} samples_in={}", s.state, s.samples_in);
                return;
            }
            _ if start.elapsed() > Duration::from_secs(20) => {
                println!("TIMEOUT waiting for a status with samples");
                std::process::exit(3);
            }
            _ => std::thread::sleep(Duration::from_millis(5)),
        }
    }
}
