//! `torquelab sweep --server https://...` through a TLS-terminating proxy the
//! test starts (rustls, a certificate from a private CA made here with rcgen):
//! with `--ca-cert` it runs and gates as over plain HTTP; without it, the
//! unknown issuer is an infrastructure failure (exit 3) that says so.

use std::net::SocketAddr;
use std::process::Command;
use std::sync::Arc;

use rcgen::{BasicConstraints, CertificateParams, DnType, IsCa, Issuer, KeyPair};
use tokio_rustls::TlsAcceptor;
use tokio_rustls::rustls::{self, pki_types::PrivateKeyDer, pki_types::PrivatePkcs8KeyDer};

use crate::cli::Server;

const BIN: &str = env!("CARGO_BIN_EXE_torquelab");
const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// A private CA's certificate (PEM) and a server certificate it signed for
/// `localhost` and 127.0.0.1, with the server's key.
fn private_ca() -> (String, rustls::ServerConfig) {
    let ca_key = KeyPair::generate().unwrap();
    let mut ca_params = CertificateParams::new(Vec::<String>::new()).unwrap();
    ca_params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca_params.distinguished_name.push(DnType::CommonName, "torquelab test CA");
    let ca = ca_params.self_signed(&ca_key).unwrap();
    let issuer = Issuer::new(ca_params, ca_key);
    let server_key = KeyPair::generate().unwrap();
    let server_params =
        CertificateParams::new(vec!["localhost".to_string(), "127.0.0.1".to_string()]).unwrap();
    let server_cert = server_params.signed_by(&server_key, &issuer).unwrap();
    let key = PrivateKeyDer::Pkcs8(PrivatePkcs8KeyDer::from(server_key.serialize_der()));
    // aws-lc-rs, the one provider in the build: reqwest's (the CLI's) and sqlx's.
    let provider = Arc::new(rustls::crypto::aws_lc_rs::default_provider());
    let config = rustls::ServerConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .unwrap()
        .with_no_client_auth()
        .with_single_cert(vec![server_cert.der().clone()], key)
        .unwrap();
    (ca.pem(), config)
}

/// Terminates TLS on a free port and forwards each connection to `upstream`.
fn tls_proxy(config: rustls::ServerConfig, upstream: SocketAddr) -> SocketAddr {
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build().unwrap();
    let listener = runtime.block_on(tokio::net::TcpListener::bind("127.0.0.1:0")).unwrap();
    let addr = listener.local_addr().unwrap();
    let acceptor = TlsAcceptor::from(Arc::new(config));
    std::thread::spawn(move || {
        runtime.block_on(async move {
            loop {
                let Ok((client, _)) = listener.accept().await else { return };
                let acceptor = acceptor.clone();
                tokio::spawn(async move {
                    // A handshake the client aborts (an unknown issuer) just ends here.
                    let Ok(mut tls) = acceptor.accept(client).await else { return };
                    let Ok(mut plain) = tokio::net::TcpStream::connect(upstream).await else { return };
                    let _ = tokio::io::copy_bidirectional(&mut tls, &mut plain).await;
                });
            }
        })
    });
    addr
}

#[test]
fn sweep_runs_against_a_server_behind_tls_with_a_private_ca() {
    let (ca_pem, config) = private_ca();
    let server = Server::start(&["--workers", "2", "--in-memory"]);
    let upstream: SocketAddr = server.url("").trim_start_matches("http://").parse().unwrap();
    let proxy = tls_proxy(config, upstream);
    let dir = tempfile::tempdir().unwrap();
    let ca_file = dir.path().join("ca.pem");
    std::fs::write(&ca_file, &ca_pem).unwrap();
    let csv = dir.path().join("runs.csv");
    let url = format!("https://localhost:{}", proxy.port());
    let sweep = |extra: &[&str]| {
        Command::new(BIN)
            .args(["sweep", "examples/sweeps/gamma-grid.json", "--server", &url, "--quiet", "--retries", "0"])
            .args(extra)
            .current_dir(ROOT)
            .env_remove("TORQUELAB_CA_CERT")
            .output()
            .unwrap()
    };

    let trusted = sweep(&["--ca-cert", ca_file.to_str().unwrap(), "--csv", csv.to_str().unwrap()]);
    let log =
        format!("{}{}", String::from_utf8_lossy(&trusted.stdout), String::from_utf8_lossy(&trusted.stderr));
    assert_eq!(trusted.status.code(), Some(0), "{log}");
    let table = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(table.lines().count(), 1 + 8, "eight runs and a header:\n{table}");
    assert!(table.lines().skip(1).all(|l| l.contains(",completed,")), "{table}");

    let untrusted = sweep(&[]);
    let err = String::from_utf8_lossy(&untrusted.stderr);
    assert_eq!(untrusted.status.code(), Some(3), "an unknown issuer is an infrastructure failure: {err}");
    assert!(err.contains("invalid peer certificate: UnknownIssuer"), "the cause is named: {err}");

    let not_pem = dir.path().join("not.pem");
    std::fs::write(&not_pem, "no certificate here").unwrap();
    let refused = sweep(&["--ca-cert", not_pem.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&refused.stderr);
    assert_eq!(refused.status.code(), Some(2), "{err}");
    assert!(err.contains("--ca-cert") && err.contains("no certificate"), "{err}");
    server.terminate();
}
