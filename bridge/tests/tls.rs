//! TLS and access control as documented (bridge/assets/router-acl.json5 and
//! zenoh-tls.json5, used here as they are, only the certificate paths changed): a
//! throwaway CA and certificates made at test time, a router on loopback over mutual TLS
//! with the example's access control, a cabinet's bridge (`cab-1`), a second bridge whose
//! certificate the CA signed but whose common name (`cab-3`) no rule allows, and a
//! monitoring watcher (`plant-monitoring`). Data of `cab-1` flows to the watcher; nothing
//! of `cab-3` does, although its bridge is connected and raises alarms.
//!
//! Needs the TLS transport: `cargo test --release -p pmtemp-bridge --features tls --test
//! tls` (not part of the default build, see docs/OPERATIONS.md).

mod support;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use pmtemp_tests::{
    Proc, STEADY_SCENARIO, args, free_port, producer_args, unique_namespace, write_config,
};
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
};
use support::{BridgeToml, alarm_lines, bridge, router, wait_for, watch};

const EXAMPLE_CA: &str = "/etc/pmtemp/tls/plant-ca.pem";

struct Pki {
    dir: PathBuf,
    issuer: Issuer<'static, KeyPair>,
}

impl Pki {
    fn new(dir: &Path) -> Pki {
        let mut ca = CertificateParams::new(Vec::<String>::new()).unwrap();
        ca.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
        ca.distinguished_name
            .push(DnType::CommonName, "pmtemp test plant CA");
        let key = KeyPair::generate().unwrap();
        let cert = ca.self_signed(&key).unwrap();
        std::fs::write(dir.join("plant-ca.pem"), cert.pem()).unwrap();
        Pki {
            dir: dir.into(),
            issuer: Issuer::new(ca, key),
        }
    }

    /// `<name>.pem` and `<name>.key`, signed by the CA, for `localhost`/127.0.0.1.
    fn issue(&self, name: &str, common_name: &str, server: bool) -> (PathBuf, PathBuf) {
        let mut p =
            CertificateParams::new(vec!["localhost".to_string(), "127.0.0.1".to_string()]).unwrap();
        p.distinguished_name.push(DnType::CommonName, common_name);
        p.extended_key_usages = vec![if server {
            ExtendedKeyUsagePurpose::ServerAuth
        } else {
            ExtendedKeyUsagePurpose::ClientAuth
        }];
        let key = KeyPair::generate().unwrap();
        let cert = p.signed_by(&key, &self.issuer).unwrap();
        let (c, k) = (
            self.dir.join(format!("{name}.pem")),
            self.dir.join(format!("{name}.key")),
        );
        std::fs::write(&c, cert.pem()).unwrap();
        std::fs::write(&k, key.serialize_pem()).unwrap();
        (c, k)
    }

    fn ca(&self) -> PathBuf {
        self.dir.join("plant-ca.pem")
    }
}

/// An example config from bridge/assets with its certificate paths pointed at `pki`'s.
fn example(name: &str, replace: &[(&str, &Path)], dir: &Path) -> PathBuf {
    let src = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("assets")
        .join(name);
    let mut text = std::fs::read_to_string(&src).unwrap();
    for (from, to) in replace {
        assert!(text.contains(from), "{name} no longer names {from}");
        text = text.replace(from, to.to_str().unwrap());
    }
    let out = dir.join(format!("test-{name}"));
    std::fs::write(&out, text).unwrap();
    out
}

/// Zenoh client config (zenoh-tls.json5) with the certificate of `who`.
fn client_config(pki: &Pki, dir: &Path, who: &str) -> PathBuf {
    let (cert, key) = pki.issue(who, who, false);
    let name = format!("{who}.json5");
    let path = example(
        "zenoh-tls.json5",
        &[
            (EXAMPLE_CA, &pki.ca()),
            ("/etc/pmtemp/tls/cab-1.key", &key),
            ("/etc/pmtemp/tls/cab-1.pem", &cert),
        ],
        dir,
    );
    let named = dir.join(name);
    std::fs::rename(path, &named).unwrap();
    named
}

#[test]
fn over_mutual_tls_the_example_acl_passes_a_listed_cabinet_and_blocks_an_unlisted_one() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let pki = Pki::new(d);
    let (router_cert, router_key) = pki.issue("router", "router.plant", true);
    let router_cfg = example(
        "router-acl.json5",
        &[
            (EXAMPLE_CA, &pki.ca()),
            ("/etc/pmtemp/tls/router.key", &router_key),
            ("/etc/pmtemp/tls/router.pem", &router_cert),
        ],
        d,
    );
    let endpoint = format!("tls/127.0.0.1:{}", free_port());
    let mut r = router(
        d,
        &endpoint,
        0,
        &["--zenoh-config", router_cfg.to_str().unwrap()],
    );

    let ns = unique_namespace("zb-tls");
    let config = write_config(d, &ns, 0, "staleness_timeout_ms = 500.0\n");
    let mut daemon = Proc::pmtemp(
        "daemon",
        d,
        &args(&["serve", "--config", config.to_str().unwrap()]),
    );
    let scenario = d.join("steady.toml");
    std::fs::write(&scenario, STEADY_SCENARIO).unwrap();
    let mut producer = Proc::pmtemp(
        "producer",
        d,
        &producer_args(&ns, 0, scenario.to_str().unwrap(), &[]),
    );

    let monitor = client_config(&pki, d, "plant-monitoring");
    let mut w = watch(
        d,
        "watch",
        &endpoint,
        &["--zenoh-config", monitor.to_str().unwrap()],
    );
    let mut bridges = Vec::new();
    for cab in ["cab-1", "cab-3"] {
        let zcfg = client_config(&pki, d, cab);
        let cfg = BridgeToml {
            cabinet: cab,
            namespace: &ns,
            drives: &[0],
            connect: &endpoint,
            top: "",
            zenoh: &format!("config_file = \"{}\"", zcfg.display()),
        }
        .write(d, &format!("{cab}-bridge"));
        bridges.push(bridge(d, &format!("{cab}-bridge"), &cfg));
    }
    let diag = |w: &Proc, bridges: &[Proc]| {
        let mut s = w.output();
        for b in bridges {
            s.push_str(&b.output());
        }
        s
    };
    let allowed = "pmtemp/test-plant/cab-1/drive-0";
    wait_for(
        &w,
        Duration::from_secs(60),
        "cab-1's data over TLS",
        |out| {
            out.lines().any(|l| {
                l.starts_with(&format!("DRIVE {allowed} "))
                    && l.contains("state=Running")
                    && !l.contains("t_c=none")
            }) && alarm_lines(out).any(|l| l.contains(allowed))
        },
    );
    // cab-3's bridge had as long, and as much to say.
    let until = Instant::now() + Duration::from_secs(3);
    while Instant::now() < until {
        std::thread::sleep(Duration::from_millis(100));
    }
    for b in &mut bridges {
        // Connected over TLS: a bridge logs that it runs only once its session is open
        // (until then it retries, and says the network is not reachable).
        assert!(
            b.try_status().is_none() && b.stderr().contains("bridge running"),
            "{} not connected\n{}",
            b.name,
            b.output()
        );
        assert!(
            b.stderr().contains(" alarm "),
            "{} raised no alarm\n{}",
            b.name,
            b.output()
        );
    }
    let out = w.stdout();
    assert!(
        !out.contains("cab-3"),
        "the ACL let cab-3 publish\n{}",
        diag(&w, &bridges)
    );
    for b in &mut bridges {
        b.terminate(Duration::from_secs(10));
    }
    w.terminate(Duration::from_secs(10));
    producer.terminate(Duration::from_secs(10));
    daemon.terminate(Duration::from_secs(10));
    r.terminate(Duration::from_secs(10));
    let summary = w
        .stdout()
        .lines()
        .find(|l| l.starts_with("SUMMARY "))
        .map(str::to_string);
    println!("bridge TLS test: cab-1 received, cab-3 blocked; {summary:?}");
}
