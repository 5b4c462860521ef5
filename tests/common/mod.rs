//! Shared helpers of the DDS tests: the isolation check, configs, spawning `knr` nodes and
//! Python peers, reading summaries.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

pub const KNR: &str = env!("CARGO_BIN_EXE_knr");

pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// DDS tests must run in a private network namespace with loopback only
/// (`launch_scripts/isolated.sh`, which the README's test command uses). Refuse otherwise:
/// RustDDS would announce itself on every interface.
pub fn require_isolation() {
    let others = knr::ros::non_loopback_interfaces().expect("read /proc/net/dev");
    assert!(
        others.is_empty(),
        "DDS tests must run inside launch_scripts/isolated.sh (loopback only); other interfaces here: {others:?}"
    );
}

/// A bundled config with edits: each `(key_line_prefix, replacement)` replaces the first line
/// that starts (after indentation) with the prefix; `(section, "")`-style inserts are done with
/// [`insert_after`].
pub fn config_text(example: &str) -> String {
    std::fs::read_to_string(root().join(format!("config/{example}.yaml"))).unwrap()
}

/// Insert `line` (indented one level deeper) right after the section header `section:`.
pub fn insert_after(text: &str, section: &str, line: &str) -> String {
    let header = format!("    {section}:\n");
    assert!(text.contains(&header), "no section {section}");
    text.replacen(&header, &format!("{header}      {line}\n"), 1)
}

/// Replace the value line of `key` (first occurrence).
pub fn set_key(text: &str, key: &str, value: &str) -> String {
    let mut out = String::new();
    let mut done = false;
    for l in text.lines() {
        let t = l.trim_start();
        if !done && t.starts_with(&format!("{key}:")) {
            let indent = &l[..l.len() - t.len()];
            out.push_str(&format!("{indent}{key}: {value}\n"));
            done = true;
        } else {
            out.push_str(l);
            out.push('\n');
        }
    }
    assert!(done, "no key {key}");
    out
}

/// Remove the `reference:` entry of the controller (follow the topic instead).
pub fn drop_reference(text: &str) -> String {
    let mut out = String::new();
    let mut skipping = false;
    for l in text.lines() {
        let t = l.trim_start();
        if t.starts_with("reference:") {
            skipping = !t.contains('[');
            continue;
        }
        if skipping {
            if t.starts_with("- ") {
                continue;
            }
            skipping = false;
        }
        out.push_str(l);
        out.push('\n');
    }
    out
}

pub fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

pub struct Node {
    pub child: Child,
    pub name: String,
}

impl Node {
    pub fn spawn(name: &str, domain: u16, cmd: &mut Command, log: &Path) -> Node {
        let f = std::fs::File::create(log).unwrap();
        let child = cmd
            .env("ROS_DOMAIN_ID", domain.to_string())
            .stdout(Stdio::from(f.try_clone().unwrap()))
            .stderr(Stdio::from(f))
            .spawn()
            .unwrap_or_else(|e| panic!("spawn {name}: {e}"));
        Node {
            child,
            name: name.into(),
        }
    }

    pub fn plant(domain: u16, config: &Path, duration: f64, log: &Path) -> Node {
        Node::spawn(
            "knr plant",
            domain,
            Command::new(KNR)
                .args(["plant", "--config"])
                .arg(config)
                .args(["--duration", &duration.to_string()]),
            log,
        )
    }

    pub fn controller(
        domain: u16,
        config: &Path,
        duration: f64,
        summary: &Path,
        log: &Path,
    ) -> Node {
        controller_with(domain, config, duration, summary, &[], log)
    }

    pub fn python(domain: u16, script: &str, args: &[&str], log: &Path) -> Node {
        Node::spawn(
            script,
            domain,
            Command::new("python3")
                .arg(root().join("launch_scripts").join(script))
                .args(args),
            log,
        )
    }

    /// Wait for exit (at most `limit`), then kill; returns whether it exited 0 by itself.
    pub fn wait(mut self, limit: Duration) -> bool {
        let t0 = Instant::now();
        loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                return s.success();
            }
            if t0.elapsed() > limit {
                let _ = self.child.kill();
                let _ = self.child.wait();
                return false;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    pub fn terminate(mut self) {
        let _ = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status();
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(5) {
            if self.child.try_wait().unwrap().is_some() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    pub fn kill(mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

pub fn summary(path: &Path) -> serde_json::Value {
    let text =
        std::fs::read_to_string(path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap()
}

pub fn f(v: &serde_json::Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("summary has no number {key}: {v}"))
}

/// The offline KNR result of `knr sim --method knr` on `example`'s shipped config over `tf_s`
/// seconds (the paper's protocol; the `results[0]` object of its `--json`), run in `dir`.
pub fn offline_knr(dir: &Path, example: &str, tf_s: f64) -> serde_json::Value {
    let text = set_key(&config_text(example), "tf_s", &format!("{tf_s:?}"));
    let cfg = write(dir, &format!("{example}_offline.yaml"), &text);
    let json = dir.join(format!("{example}_offline.json"));
    let st = Command::new(KNR)
        .arg("sim")
        .arg(&cfg)
        .args(["--method", "knr", "--json"])
        .arg(&json)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    summary(&json)["results"][0].clone()
}

/// The Python peers need the `cyclonedds` package (installed by launch_scripts/test_all.sh).
pub fn require_cyclonedds() {
    let ok = Command::new("python3")
        .args(["-c", "import cyclonedds"])
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    assert!(
        ok,
        "python3 cannot import cyclonedds: run launch_scripts/install_test_deps.sh (test_all.sh does)"
    );
}

pub fn tail(path: &Path) -> String {
    let t = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = t.lines().collect();
    lines[lines.len().saturating_sub(30)..].join("\n")
}

/// Call a ros2-client service, retrying while discovery completes (about a second).
pub async fn call<Q, P>(client: &ros2_client::Client<Q, P>, req: Q) -> P
where
    Q: ros2_client::Message + Clone + 'static,
    P: ros2_client::Message + 'static,
{
    for _ in 0..20 {
        match tokio::time::timeout(
            Duration::from_millis(1000),
            client.async_call_service(req.clone()),
        )
        .await
        {
            Ok(Ok(r)) => return r,
            _ => tokio::time::sleep(Duration::from_millis(200)).await,
        }
    }
    panic!("service did not answer");
}

/// `knr controller` with `--duration`, `--summary` and extra arguments (ROS args included).
pub fn controller_with(
    domain: u16,
    config: &Path,
    duration: f64,
    summary: &Path,
    extra: &[&str],
    log: &Path,
) -> Node {
    Node::spawn(
        "knr controller",
        domain,
        Command::new(KNR)
            .args([
                "controller",
                "--duration",
                &duration.to_string(),
                "--config",
            ])
            .arg(config)
            .arg("--summary")
            .arg(summary)
            .args(extra),
        log,
    )
}

/// A ros2-client node of the test process on `domain` (keep the context alive with it).
pub fn peer_node(domain: u16, name: &str) -> (ros2_client::Context, ros2_client::Node) {
    let ctx =
        ros2_client::Context::with_options(ros2_client::ContextOptions::new().domain_id(domain))
            .unwrap();
    let node = ctx
        .new_node(
            ros2_client::NodeName::new("/", name).unwrap(),
            ros2_client::NodeOptions::new(),
        )
        .unwrap();
    (ctx, node)
}

/// A service client for the fully-qualified service `fqn`, Enhanced mapping, ROS service QoS.
pub fn client<Q, P>(
    node: &mut ros2_client::Node,
    fqn: &str,
    ty: ros2_client::ServiceTypeName,
) -> ros2_client::Client<Q, P>
where
    Q: ros2_client::Message + Clone + 'static,
    P: ros2_client::Message + 'static,
{
    let (ns, base) = fqn.rsplit_once('/').unwrap();
    let q = knr::ros::qos::service;
    node.create_client(
        ros2_client::ServiceMapping::Enhanced,
        &ros2_client::Name::new(ns, base).unwrap(),
        &ty,
        q(),
        q(),
    )
    .unwrap()
}

/// A current-thread tokio runtime.
pub fn tokio_rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap()
}

/// The tests' one waiting loop: call `f` every `every` until it gives a value or `limit` has
/// passed (it is called at least once). Deadlines are generous bounds on how long an event may
/// take on a loaded machine, never figures a test asserts.
pub fn poll<T>(limit: Duration, every: Duration, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let t0 = Instant::now();
    loop {
        if let Some(v) = f() {
            return Some(v);
        }
        if t0.elapsed() >= limit {
            return None;
        }
        std::thread::sleep(every);
    }
}

/// [`poll`] in async code: the runtime's timer sleeps between the calls.
pub async fn poll_async<T>(
    limit: Duration,
    every: Duration,
    mut f: impl FnMut() -> Option<T>,
) -> Option<T> {
    let t0 = Instant::now();
    loop {
        if let Some(v) = f() {
            return Some(v);
        }
        if t0.elapsed() >= limit {
            return None;
        }
        tokio::time::sleep(every).await;
    }
}

/// Every message `sub` delivers within `wait`.
pub async fn take_for<M: serde::de::DeserializeOwned + 'static>(
    sub: &ros2_client::Subscription<M>,
    wait: Duration,
) -> Vec<M> {
    let mut v = Vec::new();
    poll_async(wait, Duration::from_millis(5), || {
        while let Ok(Some((m, _))) = sub.take() {
            v.push(m);
        }
        None::<()>
    })
    .await;
    v
}
