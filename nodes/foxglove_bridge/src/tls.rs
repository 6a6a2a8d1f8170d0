//! HTTPS/WSS for the bridge's port: a rustls server config from a PEM certificate chain and key
//! (browsers allow WebXR off localhost only in a secure context).

use anyhow::{Context, Result, bail};
use rustls::pki_types::pem::PemObject;
use rustls::pki_types::{CertificateDer, PrivateKeyDer};
use sha2::Digest as _;
use std::path::Path;
use std::sync::Arc;

/// A TLS acceptor serving `certificate` (PEM chain, leaf first) with `private_key` (PEM).
pub fn acceptor(certificate: &Path, private_key: &Path) -> Result<tokio_rustls::TlsAcceptor> {
    let (chain, key) = load(certificate, private_key)?;
    server(chain, key).with_context(|| {
        format!(
            "tls_private_key {} does not match tls_certificate {}",
            private_key.display(),
            certificate.display()
        )
    })
}

/// A TLS acceptor with a certificate made now for `names` (DNS names or IP addresses), and the
/// certificate's SHA-256 fingerprint (what a browser shows, to check before trusting it).
pub fn self_signed(names: &[String]) -> Result<(tokio_rustls::TlsAcceptor, String)> {
    let made =
        rcgen::generate_simple_self_signed(names.to_vec()).context("making a self-signed certificate")?;
    let der = made.cert.der().clone();
    let fingerprint =
        sha2::Sha256::digest(der.as_ref()).iter().map(|b| format!("{b:02X}")).collect::<Vec<_>>().join(":");
    let key = PrivateKeyDer::try_from(made.signing_key.serialize_der())
        .map_err(|e| anyhow::anyhow!("the generated key: {e}"))?;
    Ok((server(vec![der], key)?, fingerprint))
}

fn load(
    certificate: &Path,
    private_key: &Path,
) -> Result<(Vec<CertificateDer<'static>>, PrivateKeyDer<'static>)> {
    let chain = CertificateDer::pem_file_iter(certificate)
        .with_context(|| format!("tls_certificate {}", certificate.display()))?
        .collect::<Result<Vec<_>, _>>()
        .with_context(|| format!("tls_certificate {}: not a PEM certificate chain", certificate.display()))?;
    if chain.is_empty() {
        bail!("tls_certificate {}: no CERTIFICATE block", certificate.display());
    }
    let key = PrivateKeyDer::from_pem_file(private_key)
        .with_context(|| format!("tls_private_key {}: no PEM private key", private_key.display()))?;
    Ok((chain, key))
}

fn server(
    chain: Vec<CertificateDer<'static>>,
    key: PrivateKeyDer<'static>,
) -> Result<tokio_rustls::TlsAcceptor> {
    // ring is the one provider compiled in (the rustls build zenoh's TLS link uses); rustls
    // deprecates it for lacking post-quantum key exchange, which aws-lc-rs (a C/cmake build,
    // against this project's no-system-libraries rule) would bring
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let config = rustls::ServerConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .context("TLS protocol versions")?
        .with_no_client_auth()
        .with_single_cert(chain, key)
        .context("the certificate and key do not belong together")?;
    Ok(tokio_rustls::TlsAcceptor::from(Arc::new(config)))
}
