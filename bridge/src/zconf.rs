//! Zenoh session configurations of the bridge, the watcher and the router.

use std::path::Path;

/// `mode` `client`, `peer` or `router`; `connect`/`listen` endpoints override the file's.
///
/// Without a file: multicast scouting off (a plant's network is configured, not
/// discovered, and neighbouring cabinets, or parallel test runs, must not find each
/// other's routers by accident), and a client starts without its router and retries
/// every second at most, so a bridge comes up before the network does.
pub fn session_config(
    mode: &str,
    connect: &[String],
    listen: &[String],
    file: Option<&Path>,
) -> anyhow::Result<zenoh::Config> {
    let mut c = match file {
        Some(path) => zenoh::Config::from_file(path).map_err(|e| {
            anyhow::anyhow!(
                "Zenoh config file {}: {e}; it must be Zenoh's JSON5 configuration (see Zenoh's \
                 DEFAULT_CONFIG.json5)",
                path.display()
            )
        })?,
        None => zenoh::Config::default(),
    };
    let mut set = |key: &str, value: String| {
        c.insert_json5(key, &value)
            .map_err(|e| anyhow::anyhow!("Zenoh setting `{key}` = {value}: {e}"))
    };
    set("mode", serde_json::to_string(mode)?)?;
    if !connect.is_empty() {
        set("connect/endpoints", serde_json::to_string(connect)?)?;
    }
    if !listen.is_empty() {
        set("listen/endpoints", serde_json::to_string(listen)?)?;
    }
    if file.is_none() {
        set("scouting/multicast/enabled", "false".into())?;
        set("connect/exit_on_failure", "false".into())?;
        set("connect/timeout_ms", "0".into())?;
        set(
            "connect/retry",
            "{period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2}".into(),
        )?;
        // An express message takes a batch of its own, and Zenoh's default of 2 batches
        // for the real-time queue made the third of a cabinet's simultaneous alarms (every
        // drive goes stale at once) wait in `put` until the send thread had written the
        // first two and been woken again: 6 ms on a 2-vCPU test machine (perf sched). 16
        // is Zenoh's maximum; the batches are allocated only when used.
        set("transport/link/tx/queue/size/real_time", "16".into())?;
    }
    Ok(c)
}

/// Opens a session, retrying once a second while the endpoints cannot be reached (a
/// client's first connection must succeed; after that Zenoh reconnects by itself).
/// `None` when `stop` was set first.
pub fn open_retrying(
    config: zenoh::Config,
    stop: &std::sync::atomic::AtomicBool,
) -> anyhow::Result<Option<zenoh::Session>> {
    use zenoh::Wait;
    let mut warned = false;
    loop {
        match zenoh::open(config.clone()).wait() {
            Ok(s) => return Ok(Some(s)),
            Err(e) => {
                if !warned {
                    tracing::warn!("Zenoh network not reachable yet ({e}); retrying every second");
                    warned = true;
                }
            }
        }
        for _ in 0..20 {
            if stop.load(std::sync::atomic::Ordering::Relaxed) {
                return Ok(None);
            }
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
    }
}
