//! HTTPS to a local rustls server whose self-signed certificate the client is given as a root.

use std::sync::Arc;

use axum::Router;
use axum::routing::get;
use hyper_util::rt::TokioIo;
use hyper_util::service::TowerToHyperService;
use lifemap_client::{Client, ClientError, RetryPolicy};
use rustls::pki_types::{CertificateDer, PrivateKeyDer, PrivatePkcs8KeyDer};

/// An HTTPS server for `localhost` on an ephemeral port; returns its URL and certificate (PEM).
#[allow(deprecated)] // ring's provider (no post-quantum key exchange): enough for a test server.
async fn tls_server() -> (String, String) {
    let certified = rcgen::generate_simple_self_signed(vec!["localhost".to_owned()]).unwrap();
    let cert_pem = certified.cert.pem();
    let cert: CertificateDer<'static> = certified.cert.der().clone();
    let key = PrivateKeyDer::Pkcs8(PrivatePkcs8KeyDer::from(certified.signing_key.serialize_der()));
    let config = rustls::ServerConfig::builder_with_provider(Arc::new(
        rustls::crypto::ring::default_provider(),
    ))
    .with_safe_default_protocol_versions()
    .unwrap()
    .with_no_client_auth()
    .with_single_cert(vec![cert], key)
    .unwrap();
    let acceptor = tokio_rustls::TlsAcceptor::from(Arc::new(config));
    let router = Router::new().route(
        "/v1/maps",
        get(|| async { ([("content-type", "application/json")], r#"{"maps":[]}"#) }),
    );
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let port = listener.local_addr().unwrap().port();
    tokio::spawn(async move {
        loop {
            let Ok((tcp, _)) = listener.accept().await else { return };
            let (acceptor, router) = (acceptor.clone(), router.clone());
            tokio::spawn(async move {
                // A client that refuses the certificate ends the handshake: not an error here.
                let Ok(tls) = acceptor.accept(tcp).await else { return };
                let _ = hyper::server::conn::http1::Builder::new()
                    .serve_connection(TokioIo::new(tls), TowerToHyperService::new(router))
                    .await;
            });
        }
    });
    (format!("https://localhost:{port}"), cert_pem)
}

#[tokio::test]
async fn https_works_with_the_servers_certificate_as_a_root() {
    let (url, pem) = tls_server().await;
    let client = Client::builder(&url).root_certificate_pem(pem.as_bytes()).build().unwrap();
    assert_eq!(client.list_maps().await.unwrap(), serde_json::json!({"maps": []}));
}

#[tokio::test]
async fn https_refuses_an_unknown_certificate() {
    let (url, _) = tls_server().await;
    let client = Client::builder(&url).retry(RetryPolicy::none()).build().unwrap();
    let err = client.list_maps().await.unwrap_err();
    assert!(matches!(err, ClientError::Connect { .. }), "{err:?}");
}

#[test]
fn a_bad_root_certificate_is_a_request_error() {
    let err = Client::builder("https://localhost:1")
        .root_certificate_pem(b"not a certificate")
        .build()
        .err();
    assert!(matches!(err, Some(ClientError::Request { .. })), "{err:?}");
}
