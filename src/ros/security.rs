//! DDS Security as SROS2 sets it up: which keystore enclave a node uses, from ROS 2's own
//! environment and `--ros-args --enclave`, checked before the participant is made.
//!
//! Why here and not in RustDDS's builder alone: rcl decides *whether* to secure a participant
//! (`ROS_SECURITY_ENABLE`), *where* its files are (`ROS_SECURITY_KEYSTORE`/enclaves/ENCLAVE) and
//! *what to do* when they are missing (`ROS_SECURITY_STRATEGY`: Enforce refuses to start,
//! Permissive runs unsecured). RustDDS only takes the six files. A missing file named by its
//! path is a far clearer line than the builder's error, so the files are checked first; a bad
//! signature or certificate is RustDDS's to find, and its reason goes in the same one line.

use std::path::{Path, PathBuf};

use super::RosError;

/// The files of one enclave, with the names `ros2 security create_enclave` gives them.
pub const ENCLAVE_FILES: [&str; 6] = [
    "identity_ca.cert.pem",
    "cert.pem",
    "key.pem",
    "permissions_ca.cert.pem",
    "governance.p7s",
    "permissions.p7s",
];

/// `ROS_SECURITY_STRATEGY`, as rcl reads it: exactly `Enforce`, anything else is permissive.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Strategy {
    /// A node whose enclave is missing or incomplete refuses to start.
    Enforce,
    /// Such a node starts without security (and says so).
    Permissive,
}

/// What security a participant gets.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Security {
    /// `ROS_SECURITY_ENABLE` is not `true`: a plain participant.
    Off,
    /// Secured with the files in `dir` (the enclave `enclave` of the keystore).
    On { enclave: String, dir: PathBuf },
    /// Enabled but Permissive and the enclave is unusable: plain, with this reason to log.
    Fallback { reason: String },
}

/// Decide from the environment (`env`, rcl's variables) and `--enclave` (default `/`, as rcl;
/// `ROS_SECURITY_ENCLAVE_OVERRIDE` wins over both).
pub fn resolve(
    env: impl Fn(&str) -> Option<String>,
    enclave_arg: Option<&str>,
) -> Result<Security, RosError> {
    if env("ROS_SECURITY_ENABLE").as_deref().map(str::trim) != Some("true") {
        return Ok(Security::Off);
    }
    let strategy = match env("ROS_SECURITY_STRATEGY").as_deref().map(str::trim) {
        Some("Enforce") => Strategy::Enforce,
        _ => Strategy::Permissive,
    };
    let enclave = env("ROS_SECURITY_ENCLAVE_OVERRIDE")
        .filter(|e| !e.trim().is_empty())
        .or_else(|| enclave_arg.map(str::to_string))
        .unwrap_or_else(|| "/".to_string());
    match enclave_dir(env("ROS_SECURITY_KEYSTORE").as_deref(), &enclave) {
        Ok(dir) => Ok(Security::On { enclave, dir }),
        Err(reason) => match strategy {
            Strategy::Enforce => Err(RosError::Setup(format!(
                "security (ROS_SECURITY_STRATEGY=Enforce): {reason}"
            ))),
            Strategy::Permissive => Ok(Security::Fallback {
                reason: format!(
                    "{reason}; running WITHOUT security (ROS_SECURITY_STRATEGY is not Enforce)"
                ),
            }),
        },
    }
}

/// The enclave's directory, if the keystore has it with all six files.
fn enclave_dir(keystore: Option<&str>, enclave: &str) -> Result<PathBuf, String> {
    let ks = match keystore.map(str::trim) {
        Some(k) if !k.is_empty() => Path::new(k),
        _ => return Err("ROS_SECURITY_ENABLE=true but ROS_SECURITY_KEYSTORE is not set".into()),
    };
    if !enclave.starts_with('/') {
        return Err(format!(
            "enclave {enclave:?} must be an absolute name such as /knr/controller"
        ));
    }
    if !ks.is_dir() {
        return Err(format!("keystore {} does not exist", ks.display()));
    }
    let dir = ks.join("enclaves").join(enclave.trim_start_matches('/'));
    if !dir.is_dir() {
        return Err(format!(
            "keystore {} has no enclave {enclave} ({} is missing; make it with \
             launch_scripts/make_keystore.sh or ros2 security create_enclave)",
            ks.display(),
            dir.display()
        ));
    }
    for f in ENCLAVE_FILES {
        let p = dir.join(f);
        if let Err(e) = std::fs::File::open(&p) {
            return Err(format!(
                "enclave {enclave}: cannot read {}: {e}",
                p.display()
            ));
        }
    }
    Ok(dir)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env<'a>(vars: &'a [(&'a str, &'a str)]) -> impl Fn(&str) -> Option<String> + 'a {
        move |k| {
            vars.iter()
                .find(|(n, _)| *n == k)
                .map(|(_, v)| v.to_string())
        }
    }

    fn keystore(enclave: &str, skip: Option<&str>) -> tempfile::TempDir {
        let ks = tempfile::tempdir().unwrap();
        let dir = ks
            .path()
            .join("enclaves")
            .join(enclave.trim_start_matches('/'));
        std::fs::create_dir_all(&dir).unwrap();
        for f in ENCLAVE_FILES.iter().filter(|f| Some(**f) != skip) {
            std::fs::write(dir.join(f), "x").unwrap();
        }
        ks
    }

    #[test]
    fn rcl_rules_decide_enclave_strategy_and_fallback() {
        let ks = keystore("/knr/controller", None);
        let root = ks.path().to_str().unwrap();
        assert_eq!(
            resolve(env(&[]), Some("/knr/controller")).unwrap(),
            Security::Off
        );
        // only exactly "true" enables, as rcl
        let off = [
            ("ROS_SECURITY_ENABLE", "1"),
            ("ROS_SECURITY_KEYSTORE", root),
        ];
        assert_eq!(resolve(env(&off), None).unwrap(), Security::Off);
        let on = [
            ("ROS_SECURITY_ENABLE", "true"),
            ("ROS_SECURITY_KEYSTORE", root),
        ];
        match resolve(env(&on), Some("/knr/controller")).unwrap() {
            Security::On { enclave, dir } => {
                assert_eq!(enclave, "/knr/controller");
                assert_eq!(dir, ks.path().join("enclaves/knr/controller"));
            }
            other => panic!("{other:?}"),
        }
        // the default enclave "/" is not in this keystore: permissive falls back ...
        assert!(matches!(
            resolve(env(&on), None).unwrap(),
            Security::Fallback { .. }
        ));
        // ... Enforce refuses, naming what is missing
        let enforce = [
            ("ROS_SECURITY_ENABLE", "true"),
            ("ROS_SECURITY_KEYSTORE", root),
            ("ROS_SECURITY_STRATEGY", "Enforce"),
        ];
        let e = resolve(env(&enforce), Some("/other"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("no enclave /other"), "{e}");
        let no_keystore = [enforce[0], enforce[2]];
        let e = resolve(env(&no_keystore), None).unwrap_err().to_string();
        assert!(e.contains("ROS_SECURITY_KEYSTORE is not set"), "{e}");
        // the override wins over --enclave
        let over = [
            ("ROS_SECURITY_ENABLE", "true"),
            ("ROS_SECURITY_KEYSTORE", root),
            ("ROS_SECURITY_STRATEGY", "Enforce"),
            ("ROS_SECURITY_ENCLAVE_OVERRIDE", "/knr/controller"),
        ];
        assert!(matches!(
            resolve(env(&over), Some("/other")).unwrap(),
            Security::On { .. }
        ));
    }

    #[test]
    fn a_missing_file_is_named() {
        let ks = keystore("/knr/plant", Some("permissions.p7s"));
        let vars = [
            ("ROS_SECURITY_ENABLE", "true"),
            ("ROS_SECURITY_KEYSTORE", ks.path().to_str().unwrap()),
            ("ROS_SECURITY_STRATEGY", "Enforce"),
        ];
        let e = resolve(env(&vars), Some("/knr/plant"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("permissions.p7s"), "{e}");
    }
}
