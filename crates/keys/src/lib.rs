//! A deployment's keys for the authenticated link between its hosts (issue 42).
//!
//! A deployment has one certificate authority (CA), made once with [`init`] and kept on the
//! machine that makes the hosts' keys (its private key never travels). Each host has its own
//! key and a certificate the CA signed, made with [`host`]: its common name (CN) is the host's
//! name, the one its bridge gives as `--host`; the peer's access control names it by that CN.
//! A host's directory, the one thing copied to that host, holds:
//!
//! ```text
//! DIR/NAME/ca.pem      the deployment's CA certificate (what a peer must be signed by)
//! DIR/NAME/host.pem    this host's certificate (CN = NAME)
//! DIR/NAME/host.key    this host's private key
//! ```
//!
//! Every file is written 0600 in a 0700 directory; [`load`] refuses a private key that others
//! may read, a certificate of another name, one the CA did not sign, one not yet valid or
//! expired, each with the file and what to do.
//!
//! Keys are ECDSA P-256 (rustls and every TLS stack take them; signing is cheap on a small
//! computer). A CA lives 10 years by default, a host's certificate 1 year: a host is re-keyed
//! with `dualcam keys host NAME` again, the CA stays.

use std::fs;
use std::io::Write;
use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

use rcgen::{
    BasicConstraints, CertificateParams, DistinguishedName, DnType, ExtendedKeyUsagePurpose, IsCa,
    Issuer, KeyPair, KeyUsagePurpose, SanType,
};
use time::{Duration, OffsetDateTime};

/// The CA's files in the deployment's key directory.
pub const CA_CERT: &str = "ca.pem";
pub const CA_KEY: &str = "ca.key";
/// A host's files in its own directory.
pub const HOST_CERT: &str = "host.pem";
pub const HOST_KEY: &str = "host.key";

/// The CA's default lifetime, days.
pub const CA_DAYS: u32 = 3650;
/// A host certificate's default lifetime, days.
pub const HOST_DAYS: u32 = 365;

/// What went wrong, with the file it concerns.
#[derive(Debug, thiserror::Error)]
pub enum KeysError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "{0}: a deployment CA is already there; its hosts' certificates depend on it, so it is never overwritten (remove the directory to start a new deployment)"
    )]
    CaExists(PathBuf),
    #[error("{0}: no deployment CA here; make one with `dualcam keys init {1}`")]
    NoCa(PathBuf, String),
    #[error(
        "{path}: no keys for host `{host}`; make them on the machine that holds the CA with `dualcam keys host {host} --dir KEYS` and copy KEYS/{host}/ here"
    )]
    NoHostKeys { path: PathBuf, host: String },
    #[error(
        "{path}: the private key may be read by others (mode {mode:o}); make it the owner's alone: chmod 600 {path}"
    )]
    OpenKey { path: PathBuf, mode: u32 },
    #[error("host name `{0}`: use 1-32 of [A-Za-z0-9-] (the bridge's --host)")]
    BadName(String),
    #[error("{path}: not a certificate in PEM ({why})")]
    BadCert { path: PathBuf, why: String },
    #[error("{path}: the certificate is for `{found}`, but this host is `{want}`")]
    WrongName {
        path: PathBuf,
        found: String,
        want: String,
    },
    #[error("{cert}: not signed by this deployment's CA ({ca}): {why}")]
    NotSigned {
        cert: PathBuf,
        ca: PathBuf,
        why: String,
    },
    #[error("{path}: the certificate is not valid now (from {from} to {to}); make a new one")]
    NotValid {
        path: PathBuf,
        from: String,
        to: String,
    },
    #[error("{path}: {why}")]
    Key { path: PathBuf, why: String },
    #[error("making the certificate: {0}")]
    Generate(String),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> KeysError + '_ {
    move |source| KeysError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// `name` as a host's name, or why not.
pub fn check_name(name: &str) -> Result<(), KeysError> {
    if !name.is_empty()
        && name.len() <= 32
        && name.chars().all(|c| c.is_ascii_alphanumeric() || c == '-')
    {
        Ok(())
    } else {
        Err(KeysError::BadName(name.into()))
    }
}

/// A directory only its owner enters (made if absent).
fn private_dir(dir: &Path) -> Result<(), KeysError> {
    fs::create_dir_all(dir).map_err(io(dir))?;
    fs::set_permissions(dir, fs::Permissions::from_mode(0o700)).map_err(io(dir))
}

/// Writes `text` to `path`, mode 0600 from its creation (never readable by others, not even
/// for an instant), replacing a file that is there.
fn write_private(path: &Path, text: &str) -> Result<(), KeysError> {
    let tmp = path.with_extension("tmp");
    let _ = fs::remove_file(&tmp);
    let mut f = fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(&tmp)
        .map_err(io(&tmp))?;
    f.write_all(text.as_bytes()).map_err(io(&tmp))?;
    f.sync_all().map_err(io(&tmp))?;
    fs::rename(&tmp, path).map_err(io(path))
}

fn gen_err(e: rcgen::Error) -> KeysError {
    KeysError::Generate(e.to_string())
}

/// The validity of a certificate made now for `days` (from an hour ago: a peer whose clock is
/// a little behind still takes it).
fn validity(p: &mut CertificateParams, days: u32) {
    let now = OffsetDateTime::now_utc();
    p.not_before = now - Duration::hours(1);
    p.not_after = now + Duration::days(i64::from(days.max(1)));
}

fn ca_params(name: &str, days: u32) -> CertificateParams {
    let mut p = CertificateParams::default();
    let mut dn = DistinguishedName::new();
    dn.push(DnType::CommonName, format!("dualcam deployment CA {name}"));
    dn.push(DnType::OrganizationName, "dualcam");
    p.distinguished_name = dn;
    // it signs host certificates only, never another CA
    p.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    p.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    validity(&mut p, days);
    p
}

/// The files [`init`] made.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CaFiles {
    pub cert: PathBuf,
    pub key: PathBuf,
}

/// Makes the deployment's CA in `dir` (`ca.pem`, `ca.key`), valid `days`; `label` goes into its
/// name. Refuses a directory that already has one.
pub fn init(dir: &Path, label: &str, days: u32) -> Result<CaFiles, KeysError> {
    let (cert, key) = (dir.join(CA_CERT), dir.join(CA_KEY));
    if cert.exists() || key.exists() {
        return Err(KeysError::CaExists(dir.to_path_buf()));
    }
    private_dir(dir)?;
    let k = KeyPair::generate().map_err(gen_err)?;
    let c = ca_params(label, days).self_signed(&k).map_err(gen_err)?;
    write_private(&key, &k.serialize_pem())?;
    write_private(&cert, &c.pem())?;
    Ok(CaFiles { cert, key })
}

/// The files [`host`] made: the host's directory and what is in it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HostFiles {
    pub dir: PathBuf,
    pub ca: PathBuf,
    pub cert: PathBuf,
    pub key: PathBuf,
}

/// Makes host `name`'s key and certificate, signed by the CA in `dir`, valid `days`, into
/// `dir/name/` (with a copy of the CA's certificate): what is copied to that host. `sans` are
/// extra addresses or DNS names it is known by (the host's name always is one). Replaces an
/// older pair of that host.
pub fn host(dir: &Path, name: &str, days: u32, sans: &[String]) -> Result<HostFiles, KeysError> {
    check_name(name)?;
    let (ca_cert, ca_key) = (dir.join(CA_CERT), dir.join(CA_KEY));
    if !ca_cert.is_file() || !ca_key.is_file() {
        return Err(KeysError::NoCa(
            dir.to_path_buf(),
            dir.display().to_string(),
        ));
    }
    let ca_pem = fs::read_to_string(&ca_cert).map_err(io(&ca_cert))?;
    let ca_key_pem = fs::read_to_string(&ca_key).map_err(io(&ca_key))?;
    let ca_kp = KeyPair::from_pem(&ca_key_pem).map_err(|e| KeysError::Key {
        path: ca_key.clone(),
        why: e.to_string(),
    })?;
    let issuer = Issuer::from_ca_cert_pem(&ca_pem, ca_kp).map_err(|e| KeysError::BadCert {
        path: ca_cert.clone(),
        why: e.to_string(),
    })?;

    let mut p = CertificateParams::default();
    let mut dn = DistinguishedName::new();
    dn.push(DnType::CommonName, name);
    dn.push(DnType::OrganizationName, "dualcam");
    p.distinguished_name = dn;
    let mut alt = vec![SanType::DnsName(name.try_into().map_err(gen_err)?)];
    for s in sans {
        alt.push(match s.parse::<std::net::IpAddr>() {
            Ok(ip) => SanType::IpAddress(ip),
            Err(_) => SanType::DnsName(s.as_str().try_into().map_err(gen_err)?),
        });
    }
    p.subject_alt_names = alt;
    p.is_ca = IsCa::ExplicitNoCa;
    p.key_usages = vec![KeyUsagePurpose::DigitalSignature];
    // a bridge both listens and connects: the one certificate serves either end
    p.extended_key_usages = vec![
        ExtendedKeyUsagePurpose::ServerAuth,
        ExtendedKeyUsagePurpose::ClientAuth,
    ];
    p.use_authority_key_identifier_extension = true;
    validity(&mut p, days);
    let k = KeyPair::generate().map_err(gen_err)?;
    let c = p.signed_by(&k, &issuer).map_err(gen_err)?;

    let hd = dir.join(name);
    private_dir(&hd)?;
    let files = HostFiles {
        ca: hd.join(CA_CERT),
        cert: hd.join(HOST_CERT),
        key: hd.join(HOST_KEY),
        dir: hd,
    };
    write_private(&files.key, &k.serialize_pem())?;
    write_private(&files.cert, &c.pem())?;
    write_private(&files.ca, &ca_pem)?;
    Ok(files)
}

/// A host's keys, checked: what its bridge opens its TLS sessions with.
#[derive(Debug, Clone, PartialEq)]
pub struct HostKeys {
    pub ca: PathBuf,
    pub cert: PathBuf,
    pub key: PathBuf,
    /// The certificate's common name (= the host's name).
    pub name: String,
    /// Its expiry, Unix seconds.
    pub not_after_unix: i64,
}

impl HostKeys {
    /// Days left before the certificate expires (negative once it has).
    pub fn days_left(&self) -> f64 {
        (self.not_after_unix - OffsetDateTime::now_utc().unix_timestamp()) as f64 / 86_400.0
    }
}

fn read_pem_cert(path: &Path) -> Result<Vec<u8>, KeysError> {
    let bytes = fs::read(path).map_err(io(path))?;
    let (_, pem) = x509_parser::pem::parse_x509_pem(&bytes).map_err(|e| KeysError::BadCert {
        path: path.to_path_buf(),
        why: e.to_string(),
    })?;
    Ok(pem.contents)
}

/// The keys of host `name` in its directory `dir` (`ca.pem`, `host.pem`, `host.key`), checked:
/// the key is its owner's alone, the certificate names `name`, the CA signed it, and it is
/// valid now.
pub fn load(dir: &Path, name: &str) -> Result<HostKeys, KeysError> {
    check_name(name)?;
    let (ca, cert, key) = (dir.join(CA_CERT), dir.join(HOST_CERT), dir.join(HOST_KEY));
    for f in [&ca, &cert, &key] {
        if !f.is_file() {
            return Err(KeysError::NoHostKeys {
                path: f.clone(),
                host: name.into(),
            });
        }
    }
    let mode = fs::metadata(&key).map_err(io(&key))?.permissions().mode() & 0o777;
    if mode & 0o077 != 0 {
        return Err(KeysError::OpenKey { path: key, mode });
    }
    let key_pem = fs::read_to_string(&key).map_err(io(&key))?;
    KeyPair::from_pem(&key_pem).map_err(|e| KeysError::Key {
        path: key.clone(),
        why: e.to_string(),
    })?;
    let ca_der = read_pem_cert(&ca)?;
    let cert_der = read_pem_cert(&cert)?;
    let bad = |path: &Path| {
        let path = path.to_path_buf();
        move |e: x509_parser::nom::Err<x509_parser::error::X509Error>| KeysError::BadCert {
            path,
            why: e.to_string(),
        }
    };
    let (_, ca_x) = x509_parser::parse_x509_certificate(&ca_der).map_err(bad(&ca))?;
    let (_, x) = x509_parser::parse_x509_certificate(&cert_der).map_err(bad(&cert))?;
    let found = x
        .subject()
        .iter_common_name()
        .next()
        .and_then(|cn| cn.as_str().ok())
        .unwrap_or("")
        .to_string();
    if found != name {
        return Err(KeysError::WrongName {
            path: cert,
            found,
            want: name.into(),
        });
    }
    x.verify_signature(Some(ca_x.public_key()))
        .map_err(|e| KeysError::NotSigned {
            cert: cert.clone(),
            ca: ca.clone(),
            why: e.to_string(),
        })?;
    let v = x.validity();
    if !v.is_valid() {
        return Err(KeysError::NotValid {
            path: cert,
            from: v.not_before.to_string(),
            to: v.not_after.to_string(),
        });
    }
    Ok(HostKeys {
        not_after_unix: v.not_after.timestamp(),
        ca,
        cert,
        key,
        name: found,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mode(p: &Path) -> u32 {
        fs::metadata(p).unwrap().permissions().mode() & 0o777
    }

    #[test]
    fn a_host_made_by_the_ca_loads_and_its_files_are_private() {
        let d = tempfile::tempdir().unwrap();
        let keys = d.path().join("keys");
        let ca = init(&keys, "test", CA_DAYS).unwrap();
        assert_eq!(mode(&keys), 0o700);
        assert_eq!((mode(&ca.cert), mode(&ca.key)), (0o600, 0o600));
        let h = host(&keys, "vehicle", HOST_DAYS, &["10.213.0.2".into()]).unwrap();
        assert_eq!(mode(&h.dir), 0o700);
        for f in [&h.ca, &h.cert, &h.key] {
            assert_eq!(mode(f), 0o600, "{}", f.display());
        }
        let k = load(&h.dir, "vehicle").unwrap();
        assert_eq!(k.name, "vehicle");
        let days = k.days_left();
        assert!((364.0..=365.1).contains(&days), "{days}");
        // the CA is never made twice over
        assert!(matches!(
            init(&keys, "test", CA_DAYS),
            Err(KeysError::CaExists(_))
        ));
    }

    #[test]
    fn load_refuses_by_cause_and_names_the_file() {
        let d = tempfile::tempdir().unwrap();
        let (a, b) = (d.path().join("a"), d.path().join("b"));
        init(&a, "a", CA_DAYS).unwrap();
        init(&b, "b", CA_DAYS).unwrap();
        let g = host(&a, "ground", HOST_DAYS, &[]).unwrap();
        // another name
        let e = load(&g.dir, "vehicle").unwrap_err();
        assert!(matches!(e, KeysError::WrongName { .. }), "{e}");
        assert!(e.to_string().contains("ground"), "{e}");
        // a certificate of another CA beside this CA's certificate
        let other = host(&b, "ground", HOST_DAYS, &[]).unwrap();
        fs::copy(&other.cert, &g.cert).unwrap();
        fs::copy(&other.key, &g.key).unwrap();
        let e = load(&g.dir, "ground").unwrap_err();
        assert!(matches!(e, KeysError::NotSigned { .. }), "{e}");
        // a key others may read
        let g = host(&a, "ground", HOST_DAYS, &[]).unwrap();
        fs::set_permissions(&g.key, fs::Permissions::from_mode(0o644)).unwrap();
        let e = load(&g.dir, "ground").unwrap_err();
        assert!(matches!(e, KeysError::OpenKey { mode: 0o644, .. }), "{e}");
        assert!(e.to_string().contains("chmod 600"), "{e}");
        // nothing there
        let e = load(&d.path().join("none"), "ground").unwrap_err();
        assert!(e.to_string().contains("dualcam keys host ground"), "{e}");
        // no CA to sign with
        let e = host(&d.path().join("none"), "ground", 1, &[]).unwrap_err();
        assert!(matches!(e, KeysError::NoCa(..)), "{e}");
        // a name the bridge would refuse
        assert!(matches!(
            host(&a, "gr ound", 1, &[]),
            Err(KeysError::BadName(_))
        ));
        // garbage for a certificate
        fs::write(&g.cert, "not a certificate").unwrap();
        fs::set_permissions(&g.key, fs::Permissions::from_mode(0o600)).unwrap();
        assert!(matches!(
            load(&g.dir, "ground"),
            Err(KeysError::BadCert { .. })
        ));
    }

    #[test]
    fn an_expired_certificate_is_refused() {
        let d = tempfile::tempdir().unwrap();
        init(d.path(), "t", CA_DAYS).unwrap();
        let h = host(d.path(), "ground", HOST_DAYS, &[]).unwrap();
        // re-sign the host's key with a validity that ended yesterday
        let ca_pem = fs::read_to_string(d.path().join(CA_CERT)).unwrap();
        let ca_k = KeyPair::from_pem(&fs::read_to_string(d.path().join(CA_KEY)).unwrap()).unwrap();
        let issuer = Issuer::from_ca_cert_pem(&ca_pem, ca_k).unwrap();
        let k = KeyPair::from_pem(&fs::read_to_string(&h.key).unwrap()).unwrap();
        let mut p = CertificateParams::new(vec!["ground".to_string()]).unwrap();
        p.distinguished_name.push(DnType::CommonName, "ground");
        let now = OffsetDateTime::now_utc();
        p.not_before = now - Duration::days(10);
        p.not_after = now - Duration::days(1);
        fs::write(&h.cert, p.signed_by(&k, &issuer).unwrap().pem()).unwrap();
        let e = load(&h.dir, "ground").unwrap_err();
        assert!(matches!(e, KeysError::NotValid { .. }), "{e}");
    }
}
