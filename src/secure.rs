//! The secure zenoh profile (issue 14, "Secured transport"): a certificate directory with a CA,
//! one certificate and key per sensor node, `coax` and `consumer` (`coax certs init DIR`), and the
//! zenoh session config of each certificate, rendered from `config/zenoh/secure.json5`.
//!
//! The directory, written whole or not at all (built next to DIR, renamed into place):
//!
//! ```text
//! DIR/ca.pem  ca.key                   the CA (keep ca.key offline once the certificates exist)
//! DIR/<name>.pem  <name>.key           one per name in [`cert_names`], common name = <name>
//! DIR/zenoh/<name>.json5               that certificate's zenoh session config
//! DIR/hosts.txt                        the names every certificate carries, one per line
//! ```
//!
//! Keys are PKCS#8 ECDSA P-256 with mode 0600, the directory 0700. Every leaf certificate has the
//! SANs `localhost`, `127.0.0.1` and `::1` plus the hosts given with `--host` (zenoh's TLS link
//! checks the server name on connect, so a sensor reached at 192.168.1.20 needs that name in its
//! certificates) and both the serverAuth and clientAuth extended key usages, since a peer uses
//! one certificate for its listener and for its outgoing links.

use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

use rcgen::{
    BasicConstraints, CertificateParams, CertifiedIssuer, DistinguishedName, DnType, ExtendedKeyUsagePurpose,
    IsCa, KeyPair, KeyUsagePurpose,
};

/// The profile's template (placeholders `${CERTS_DIR}` and `${NAME}`).
pub const TEMPLATE: &str = include_str!("../config/zenoh/secure.json5");

/// Common name of the consumers' certificate: may only subscribe to the output topics.
pub const CONSUMER: &str = "consumer";

/// Common name of the command-line tool's certificate (`coax launch`'s hub and monitor, `coax
/// topic`): a sensor subject.
pub const CLI: &str = "coax";

/// Every certificate `certs init` writes besides the CA: the nodes of a launch, [`CLI`] and
/// [`CONSUMER`]. The template's ACL subjects list the same names.
pub fn cert_names() -> Vec<&'static str> {
    crate::launch::file::NODES.iter().copied().chain([CLI, CONSUMER]).collect()
}

/// Subject alternative names of every leaf certificate (the loopback names; `--host` adds more).
pub const SANS: &[&str] = &["localhost", "127.0.0.1", "::1"];

/// The file listing the names the directory's certificates carry.
pub const HOSTS_FILE: &str = "hosts.txt";

/// What can go wrong making or using a certificate directory.
#[derive(Debug, thiserror::Error)]
pub enum SecureError {
    /// DIR exists and `--force` was not given.
    #[error("{} exists: refusing to overwrite certificates without --force", path.display())]
    Exists {
        /// the directory
        path: PathBuf,
    },
    /// A file system operation failed.
    #[error("{what} {}: {source}", path.display())]
    Io {
        /// what was being done
        what: &'static str,
        /// on which path
        path: PathBuf,
        /// the cause
        source: std::io::Error,
    },
    /// Key or certificate generation failed.
    #[error("cannot make the certificate of {name:?}: {source}")]
    Cert {
        /// common name
        name: String,
        /// the cause
        source: rcgen::Error,
    },
    /// The validity period is not 1 to 36500 days.
    #[error("--valid-days {days}: expected 1 to 36500 days")]
    ValidDays {
        /// requested
        days: u32,
    },
    /// A file of the directory is missing (not made by `coax certs init`).
    #[error("{}: missing; make the directory with `coax certs init {}`", path.display(), dir.display())]
    Missing {
        /// the missing file
        path: PathBuf,
        /// the directory
        dir: PathBuf,
    },
    /// A `--host` that is neither an IP address nor a DNS name.
    #[error("--host {host:?}: {why}")]
    BadHost {
        /// as given
        host: String,
        /// what is wrong with it
        why: &'static str,
    },
    /// The launch's endpoint names a host the certificates do not carry: every TLS link to it
    /// would fail its name check.
    #[error(
        "--secure: the endpoint's host {host} is not a name of the certificates in {} ({}): every \
         TLS link to it would fail the name check; make certificates for it with `coax certs init \
         {} --force --host {host}`",
        dir.display(),
        names.join(", "),
        dir.display()
    )]
    HostNotInCertificates {
        /// the endpoint's host
        host: String,
        /// the names the certificates carry
        names: Vec<String>,
        /// the directory
        dir: PathBuf,
    },
    /// The directory's path is not valid UTF-8 (it goes into the json5 configs).
    #[error("{}: the certificate directory's path must be valid UTF-8", path.display())]
    NotUtf8 {
        /// the directory
        path: PathBuf,
    },
}

fn io(what: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> SecureError {
    let path = path.to_path_buf();
    move |source| SecureError::Io { what, path, source }
}

/// The template rendered for certificate `name` in directory `certs_dir` (absolute).
pub fn render(certs_dir: &str, name: &str) -> String {
    // JSON string escaping without the quotes: the placeholders sit inside json5 strings
    let quoted = serde_json::Value::from(certs_dir).to_string();
    let escaped = &quoted[1..quoted.len() - 1];
    let (mode, listen) = if name == CONSUMER { ("client", "[]") } else { ("peer", r#"["tls/127.0.0.1:0"]"#) };
    TEMPLATE
        .replace("${CERTS_DIR}", escaped)
        .replace("${NAME}", name)
        .replace("${MODE}", mode)
        .replace("${LISTEN}", listen)
}

/// The zenoh config file of certificate `name` in `dir`.
pub fn config_path(dir: &Path, name: &str) -> PathBuf {
    dir.join("zenoh").join(format!("{name}.json5"))
}

/// Check that `dir` is a certificate directory with `name`'s certificate, key and config;
/// returns the config's path.
pub fn require(dir: &Path, name: &str) -> Result<PathBuf, SecureError> {
    for path in [dir.join("ca.pem"), dir.join(format!("{name}.pem")), dir.join(format!("{name}.key"))]
        .into_iter()
        .chain(std::iter::once(config_path(dir, name)))
    {
        if !path.is_file() {
            return Err(SecureError::Missing { path, dir: dir.to_path_buf() });
        }
    }
    Ok(config_path(dir, name))
}

/// What `certs init` wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Written {
    /// the directory (absolute)
    pub dir: PathBuf,
    /// the certificates' common names, CA excluded
    pub names: Vec<String>,
    /// validity of every certificate, days from now
    pub valid_days: u32,
    /// the subject alternative names of every leaf certificate
    pub sans: Vec<String>,
}

/// Check one `--host`: an IP address, or a DNS name (letters, digits, hyphens; dot-separated
/// labels of 1 to 63 characters, none starting or ending with a hyphen).
pub fn check_host(host: &str) -> Result<(), SecureError> {
    let bad = |why| Err(SecureError::BadHost { host: host.to_owned(), why });
    if host.parse::<std::net::IpAddr>().is_ok() {
        return Ok(());
    }
    if host.is_empty() || host.len() > 253 {
        return bad("expected an IP address or a DNS name of 1 to 253 characters");
    }
    for label in host.trim_end_matches('.').split('.') {
        if label.is_empty() || label.len() > 63 {
            return bad("each dot-separated part of a DNS name has 1 to 63 characters");
        }
        if !label.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-') {
            return bad("a DNS name has only letters, digits, hyphens and dots (or give an IP address)");
        }
        if label.starts_with('-') || label.ends_with('-') {
            return bad("a part of a DNS name may not start or end with a hyphen");
        }
    }
    if host.parse::<std::net::Ipv4Addr>().is_err()
        && host.split('.').all(|l| l.bytes().all(|b| b.is_ascii_digit()))
    {
        return bad("looks like an IPv4 address but is not one");
    }
    Ok(())
}

/// The names the certificates in `dir` carry (its [`HOSTS_FILE`]); `None` for a directory made
/// before the file existed (its certificates carry [`SANS`]).
pub fn certificate_hosts(dir: &Path) -> Result<Option<Vec<String>>, SecureError> {
    let path = dir.join(HOSTS_FILE);
    match std::fs::read_to_string(&path) {
        Ok(text) => Ok(Some(
            text.lines()
                .map(str::trim)
                .filter(|l| !l.is_empty() && !l.starts_with('#'))
                .map(str::to_owned)
                .collect(),
        )),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(source) => Err(SecureError::Io { what: "cannot read", path, source }),
    }
}

/// The host of a zenoh locator `proto/HOST:PORT` (`[v6]:port` gives `v6`), metadata after `?`
/// or `#` ignored.
pub fn endpoint_host(endpoint: &str) -> Option<&str> {
    let addr = endpoint.split_once('/')?.1;
    let addr = addr.split(['?', '#']).next()?;
    if let Some(rest) = addr.strip_prefix('[') {
        return rest.split_once(']').map(|(h, _)| h);
    }
    addr.rsplit_once(':').map(|(h, _)| h)
}

/// Refuse a launch endpoint whose host the certificates of `dir` do not name (the TLS name check
/// on every link to it would fail, as a hang of retried connections rather than an error).
pub fn check_endpoint_named(dir: &Path, endpoint: &str) -> Result<(), SecureError> {
    let Some(host) = endpoint_host(endpoint) else { return Ok(()) };
    let names = certificate_hosts(dir)?.unwrap_or_else(|| SANS.iter().map(|s| (*s).to_owned()).collect());
    let same = |n: &String| match (n.parse::<std::net::IpAddr>(), host.parse::<std::net::IpAddr>()) {
        (Ok(a), Ok(b)) => a == b,
        _ => n.trim_end_matches('.').eq_ignore_ascii_case(host.trim_end_matches('.')),
    };
    if names.iter().any(same) {
        Ok(())
    } else {
        Err(SecureError::HostNotInCertificates { host: host.to_owned(), names, dir: dir.to_path_buf() })
    }
}

fn distinguished_name(common_name: &str) -> DistinguishedName {
    let mut dn = DistinguishedName::new();
    dn.push(DnType::OrganizationName, "Coax sensor");
    dn.push(DnType::CommonName, common_name);
    dn
}

fn validity(params: &mut CertificateParams, valid_days: u32) {
    let now = time::OffsetDateTime::now_utc();
    // an hour of slack for clocks a little behind
    params.not_before = now - time::Duration::hours(1);
    params.not_after = now + time::Duration::days(i64::from(valid_days));
}

/// Write a file with `mode` (set before the contents go in).
fn write_file(path: &Path, contents: &str, mode: u32) -> Result<(), SecureError> {
    use std::io::Write as _;
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(mode)
        .open(path)
        .map_err(io("cannot create", path))?;
    f.set_permissions(std::fs::Permissions::from_mode(mode)).map_err(io("cannot set the mode of", path))?;
    f.write_all(contents.as_bytes()).map_err(io("cannot write", path))?;
    f.sync_all().map_err(io("cannot write", path))
}

/// `coax certs init DIR`: make the CA, the certificates of [`cert_names`] (named [`SANS`] and
/// `hosts`) and their zenoh configs in `dir`. An existing `dir` is refused unless `force`; then
/// it is replaced whole.
pub fn init(dir: &Path, force: bool, valid_days: u32, hosts: &[String]) -> Result<Written, SecureError> {
    if !(1..=36500).contains(&valid_days) {
        return Err(SecureError::ValidDays { days: valid_days });
    }
    let mut sans: Vec<String> = SANS.iter().map(|s| (*s).to_owned()).collect();
    for h in hosts {
        check_host(h)?;
        if !sans.iter().any(|s| s.eq_ignore_ascii_case(h)) {
            sans.push(h.clone());
        }
    }
    let exists = std::fs::symlink_metadata(dir).is_ok();
    if exists && !force {
        return Err(SecureError::Exists { path: dir.to_path_buf() });
    }
    let parent = match dir.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    std::fs::create_dir_all(&parent).map_err(io("cannot create", &parent))?;
    let parent = std::fs::canonicalize(&parent).map_err(io("cannot resolve", &parent))?;
    let Some(file_name) = dir.file_name() else {
        return Err(SecureError::Io {
            what: "not a directory name:",
            path: dir.to_path_buf(),
            source: std::io::Error::from(std::io::ErrorKind::InvalidInput),
        });
    };
    let target = parent.join(file_name);
    let Some(target_str) = target.to_str() else {
        return Err(SecureError::NotUtf8 { path: target });
    };

    // built next to the target and renamed into place: a failure leaves no half directory
    let temp = tempfile::Builder::new()
        .prefix(&format!(".{}.partial-", file_name.to_string_lossy()))
        .tempdir_in(&parent)
        .map_err(io("cannot create a temporary directory in", &parent))?;
    let build = temp.path();
    std::fs::set_permissions(build, std::fs::Permissions::from_mode(0o700))
        .map_err(io("cannot set the mode of", build))?;
    std::fs::create_dir(build.join("zenoh")).map_err(io("cannot create", &build.join("zenoh")))?;

    let cert_err = |name: &str| {
        let name = name.to_owned();
        move |source| SecureError::Cert { name, source }
    };
    let ca_key = KeyPair::generate().map_err(cert_err("ca"))?;
    let mut ca_params = CertificateParams::default();
    ca_params.distinguished_name = distinguished_name("Coax sensor CA");
    ca_params.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    ca_params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    validity(&mut ca_params, valid_days);
    let ca_pem_key = ca_key.serialize_pem();
    let ca = CertifiedIssuer::self_signed(ca_params, ca_key).map_err(cert_err("ca"))?;
    write_file(&build.join("ca.pem"), &ca.pem(), 0o644)?;
    write_file(&build.join("ca.key"), &ca_pem_key, 0o600)?;

    for name in cert_names() {
        let key = KeyPair::generate().map_err(cert_err(name))?;
        let mut params = CertificateParams::new(sans.clone()).map_err(cert_err(name))?;
        params.distinguished_name = distinguished_name(name);
        params.is_ca = IsCa::ExplicitNoCa;
        params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        params.extended_key_usages =
            vec![ExtendedKeyUsagePurpose::ServerAuth, ExtendedKeyUsagePurpose::ClientAuth];
        params.use_authority_key_identifier_extension = true;
        validity(&mut params, valid_days);
        let cert = params.signed_by(&key, &ca).map_err(cert_err(name))?;
        write_file(&build.join(format!("{name}.pem")), &cert.pem(), 0o644)?;
        write_file(&build.join(format!("{name}.key")), &key.serialize_pem(), 0o600)?;
        write_file(&config_path(build, name), &render(target_str, name), 0o644)?;
    }
    let hosts_text = format!(
        "# the names every certificate here carries (coax certs init --host adds to them)\n{}\n",
        sans.join("\n")
    );
    write_file(&build.join(HOSTS_FILE), &hosts_text, 0o644)?;

    let build = temp.keep();
    if exists {
        // force: the old directory goes only once the new one is complete
        let old = parent.join(format!(".{}.old-{}", file_name.to_string_lossy(), std::process::id()));
        std::fs::rename(&target, &old).map_err(io("cannot move aside", &target))?;
        std::fs::rename(&build, &target).map_err(io("cannot rename into place", &target))?;
        if std::fs::metadata(&old).is_ok_and(|m| m.is_dir()) {
            std::fs::remove_dir_all(&old).map_err(io("cannot remove", &old))?;
        } else {
            std::fs::remove_file(&old).map_err(io("cannot remove", &old))?;
        }
    } else {
        std::fs::rename(&build, &target).map_err(io("cannot rename into place", &target))?;
    }
    Ok(Written {
        dir: target,
        names: cert_names().iter().map(|s| (*s).to_owned()).collect(),
        valid_days,
        sans,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn every_rendered_config_parses_and_names_its_files() {
        for name in cert_names() {
            let text = render("/tmp/co\"ax", name);
            let cfg = zenoh::Config::from_json5(&text).unwrap();
            let get = |k: &str| serde_json::from_str::<serde_json::Value>(&cfg.get_json(k).unwrap()).unwrap();
            assert_eq!(get("transport/link/tls/connect_certificate"), format!("/tmp/co\"ax/{name}.pem"));
            assert_eq!(get("transport/link/tls/listen_private_key"), format!("/tmp/co\"ax/{name}.key"));
            assert_eq!(get("transport/link/tls/enable_mtls"), true);
            assert_eq!(get("access_control/enabled"), true);
            assert_eq!(get("access_control/default_permission"), "deny");
            // the sensor's sessions are loopback peers; a consumer (maybe on another host) is a
            // client of the launch's router
            let (mode, listen) = if name == CONSUMER {
                ("client", serde_json::json!([]))
            } else {
                ("peer", serde_json::json!(["tls/127.0.0.1:0"]))
            };
            assert_eq!(get("mode"), mode, "{name}");
            assert_eq!(get("listen/endpoints"), listen, "{name}");
        }
    }

    #[test]
    fn acl_subjects_are_the_certificate_names() {
        let cfg = zenoh::Config::from_json5(&render("/x", CLI)).unwrap();
        let subjects: serde_json::Value =
            serde_json::from_str(&cfg.get_json("access_control/subjects").unwrap()).unwrap();
        let mut listed: Vec<String> = subjects
            .as_array()
            .unwrap()
            .iter()
            .flat_map(|s| s["cert_common_names"].as_array().unwrap().iter())
            .map(|n| n.as_str().unwrap().to_owned())
            .collect();
        listed.sort();
        let mut names: Vec<String> = cert_names().iter().map(|s| (*s).to_owned()).collect();
        names.sort();
        assert_eq!(listed, names);
    }

    #[test]
    fn init_writes_private_keys_and_refuses_to_overwrite() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("certs");
        let w = init(&dir, false, 30, &[]).unwrap();
        assert_eq!(w.names.len(), cert_names().len());
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode(&dir), 0o700);
        assert_eq!(mode(&dir.join("ca.key")), 0o600);
        for name in cert_names() {
            assert_eq!(mode(&dir.join(format!("{name}.key"))), 0o600, "{name}");
            require(&dir, name).unwrap();
        }
        let before = std::fs::read(dir.join("ca.pem")).unwrap();
        assert!(matches!(init(&dir, false, 30, &[]), Err(SecureError::Exists { .. })));
        assert_eq!(std::fs::read(dir.join("ca.pem")).unwrap(), before, "refused, yet changed");
        init(&dir, true, 30, &[]).unwrap();
        assert_ne!(std::fs::read(dir.join("ca.pem")).unwrap(), before, "--force must make a new CA");
        assert!(matches!(init(&dir, true, 0, &[]), Err(SecureError::ValidDays { days: 0 })));
        // nothing left behind next to it
        let names: Vec<_> = std::fs::read_dir(tmp.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names, vec![std::ffi::OsString::from("certs")]);
    }

    #[test]
    fn hosts_are_checked_and_carried_by_every_certificate() {
        for good in ["10.231.0.1", "fe80::1", "sensor", "sensor-7.lab.example.org", "robot.local."] {
            check_host(good).unwrap();
        }
        for bad in ["", "-x", "x-", "a..b", "under_score", "10.0.0.300", "http://x", &"a".repeat(64)] {
            assert!(matches!(check_host(bad), Err(SecureError::BadHost { .. })), "{bad:?} accepted");
        }
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("certs");
        let w =
            init(&dir, false, 30, &["10.231.0.1".into(), "sensor.lab".into(), "LOCALHOST".into()]).unwrap();
        assert_eq!(w.sans, ["localhost", "127.0.0.1", "::1", "10.231.0.1", "sensor.lab"]);
        assert_eq!(certificate_hosts(&dir).unwrap().unwrap(), w.sans);
        // the SANs are in the certificate itself, not only in hosts.txt (read by openssl)
        let out = std::process::Command::new("openssl")
            .args(["x509", "-noout", "-ext", "subjectAltName", "-in"])
            .arg(dir.join("consumer.pem"))
            .output()
            .expect("openssl (Debian's openssl package) reads the certificate");
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let text = String::from_utf8_lossy(&out.stdout);
        let in_cert: Vec<&str> = text.lines().skip(1).flat_map(|l| l.split(',')).map(str::trim).collect();
        assert_eq!(
            in_cert,
            [
                "DNS:localhost",
                "IP Address:127.0.0.1",
                "IP Address:0:0:0:0:0:0:0:1",
                "IP Address:10.231.0.1",
                "DNS:sensor.lab"
            ],
            "{text}"
        );
        check_endpoint_named(&dir, "tls/10.231.0.1:7447").unwrap();
        check_endpoint_named(&dir, "tls/[::1]:7447").unwrap();
        check_endpoint_named(&dir, "tls/Sensor.Lab:7447").unwrap();
        let e = check_endpoint_named(&dir, "tls/10.231.0.2:7447").unwrap_err().to_string();
        assert!(
            e.contains("10.231.0.2") && e.contains("--host 10.231.0.2") && e.contains("sensor.lab"),
            "{e}"
        );
        assert!(matches!(init(&dir, true, 30, &["a b".into()]), Err(SecureError::BadHost { .. })));
        assert!(dir.join("consumer.pem").is_file(), "a refused --host must leave the old directory");
        assert_eq!(endpoint_host("tls/127.0.0.1:7447#iface=lo"), Some("127.0.0.1"));
        assert_eq!(endpoint_host("nonsense"), None);
    }
}
