//! Issue 13, against the real binary: API keys (HTTP and gRPC, rotation by SIGHUP), TLS and
//! mutual TLS with real clients (reqwest over rustls, a tonic TLS channel, curl) and
//! certificate rotation, the admin port, hot reload under load (a swap with no failed request
//! and no readiness drop, a broken replacement that leaves the old version serving, removal,
//! SIGHUP, --watch-models), CORS and origins, and reflection switched off.

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use common::process::Server;
use common::{fixture, read};
use fisheyedet::server::grpc::pb;
use serde_json::Value;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Identity};

const KEY_A: &str = "fleet-key-aaaaaaaaaaaaaaaa";
const KEY_B: &str = "fleet-key-bbbbbbbbbbbbbbbb";
const KEY_C: &str = "fleet-key-cccccccccccccccc";

fn frame_form() -> reqwest::multipart::Form {
    let mut form = reqwest::multipart::Form::new();
    for cam in ["FV", "MVL", "MVR", "RV"] {
        let jpg = common::synth_frame(cam);
        form = form.part(cam, reqwest::multipart::Part::bytes(jpg).file_name("f.jpg"));
    }
    form
}

fn grpc_frames(model: &str) -> pb::DetectFramesRequest {
    pb::DetectFramesRequest {
        model: model.into(),
        frames: ["FV", "MVL"]
            .iter()
            .map(|c| pb::Frame {
                camera: c.to_string(),
                image: common::synth_frame(c).into(),
                raw: None,
            })
            .collect(),
        ..Default::default()
    }
}

fn with_key<T>(message: T, key: &str) -> tonic::Request<T> {
    let mut r = tonic::Request::new(message);
    r.metadata_mut()
        .insert("authorization", format!("Bearer {key}").parse().unwrap());
    r
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn api_keys_guard_every_call_but_the_probes_and_rotate_on_sighup() {
    let keys = tempfile::NamedTempFile::new().unwrap();
    std::fs::write(keys.path(), format!("# fleet keys\n{KEY_A}\n{KEY_B}\n")).unwrap();
    let srv = Server::start(
        &["polygon.onnx"],
        &["--api-keys-file", keys.path().to_str().unwrap()],
    );
    srv.wait_ready().await;
    let c = reqwest::Client::new();
    let base = format!("http://{}", srv.http);
    let get = |path: &str, key: Option<&str>| {
        let mut rb = c.get(format!("{base}{path}"));
        if let Some(k) = key {
            rb = rb.bearer_auth(k);
        }
        rb.send()
    };
    // Probes and the API description are open.
    for path in [
        "/health/live",
        "/health/ready",
        "/v2/health/ready",
        "/openapi.json",
    ] {
        assert_eq!(get(path, None).await.unwrap().status(), 200, "{path}");
    }
    // Everything else needs a key: the API, v2, metrics, and unknown paths (no probing).
    for path in [
        "/v1/models",
        "/v2/models/polygon",
        "/metrics",
        "/no/such/path",
    ] {
        let r = get(path, None).await.unwrap();
        assert_eq!(r.status(), 401, "{path}");
        assert_eq!(r.headers()["www-authenticate"], "Bearer");
        let body: Value = r.json().await.unwrap();
        assert_eq!(body["error"]["code"], "unauthenticated", "{path}");
        let wrong = get(path, Some("fleet-key-not-a-real-one-000"))
            .await
            .unwrap();
        assert_eq!(wrong.status(), 401, "{path}");
        let body: Value = wrong.json().await.unwrap();
        assert!(
            body["error"]["message"]
                .as_str()
                .unwrap()
                .contains("not valid")
        );
    }
    let models: Value = get("/v1/models", Some(KEY_B))
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let version = models["models"][0]["version"].as_str().unwrap().to_string();
    assert_eq!(version.len(), 12);
    let r = c
        .post(format!("{base}/v1/models/polygon/frames"))
        .bearer_auth(KEY_A)
        .multipart(frame_form())
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(r.headers()["x-model-version"], version.as_str());
    let body: Value = r.json().await.unwrap();
    assert_eq!(body["model_version"], version.as_str());
    assert_eq!(body["cameras"].as_array().unwrap().len(), 4);

    // gRPC: the detector and v2 need the key; health and v2 liveness do not.
    let ch = Channel::from_shared(format!("http://{}", srv.grpc))
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut det = pb::detector_client::DetectorClient::new(ch.clone());
    let e = det.list_models(pb::ListModelsRequest {}).await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::Unauthenticated, "{e:?}");
    assert_eq!(
        e.metadata().get("fisheyedet-error-code").unwrap(),
        "unauthenticated"
    );
    let e = det
        .list_models(with_key(
            pb::ListModelsRequest {},
            "fleet-key-not-a-real-one-000",
        ))
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::Unauthenticated);
    let listed = det
        .list_models(with_key(pb::ListModelsRequest {}, KEY_A))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(listed.models[0].version, version);
    let frames = det
        .detect_frames(with_key(grpc_frames("polygon"), KEY_A))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(frames.model_version, version);
    let mut health = tonic_health::pb::health_client::HealthClient::new(ch.clone());
    let h = health
        .check(tonic_health::pb::HealthCheckRequest::default())
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        h.status,
        tonic_health::pb::health_check_response::ServingStatus::Serving as i32
    );
    let mut v2 = pb::inference::grpc_inference_service_client::GrpcInferenceServiceClient::new(ch);
    assert!(
        v2.server_ready(pb::inference::ServerReadyRequest {})
            .await
            .unwrap()
            .into_inner()
            .ready
    );
    let e = v2
        .model_ready(pb::inference::ModelReadyRequest {
            name: "polygon".into(),
            version: String::new(),
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::Unauthenticated);

    // Refusals are counted by protocol and reason.
    let metrics = get("/metrics", Some(KEY_A))
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    for line in [
        "fisheyedet_auth_failures_total{protocol=\"http\",reason=\"missing\"} 4",
        "fisheyedet_auth_failures_total{protocol=\"http\",reason=\"wrong\"} 4",
        "fisheyedet_auth_failures_total{protocol=\"grpc\",reason=\"missing\"} 2",
        "fisheyedet_auth_failures_total{protocol=\"grpc\",reason=\"wrong\"} 1",
    ] {
        common::assert_metric(&metrics, line);
    }

    // Rotation: after SIGHUP the new file is in force, the old keys are not.
    std::fs::write(keys.path(), format!("{KEY_C}\n")).unwrap();
    srv.hangup();
    srv.wait_log("API keys reloaded").await;
    assert_eq!(get("/v1/models", Some(KEY_A)).await.unwrap().status(), 401);
    assert_eq!(get("/v1/models", Some(KEY_C)).await.unwrap().status(), 200);
    // A key is never written to the log.
    let log = srv.log.lock().unwrap().join("\n");
    for k in [KEY_A, KEY_B, KEY_C, "fleet-key-not-a-real-one-000"] {
        assert!(!log.contains(k), "the log shows a key");
    }
}

/// A CA and a certificate it signed for localhost and 127.0.0.1 (PEM: CA, cert, key).
struct Pki {
    ca: String,
    cert: String,
    key: String,
}

fn pki(name: &str, client: bool) -> Pki {
    use rcgen::{
        BasicConstraints, CertificateParams, CertifiedIssuer, DnType, ExtendedKeyUsagePurpose,
        IsCa, KeyPair,
    };
    let mut ca = CertificateParams::new(Vec::<String>::new()).unwrap();
    ca.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca.distinguished_name
        .push(DnType::CommonName, format!("{name} test CA"));
    let ca = CertifiedIssuer::self_signed(ca, KeyPair::generate().unwrap()).unwrap();
    let mut leaf =
        CertificateParams::new(vec!["localhost".to_string(), "127.0.0.1".to_string()]).unwrap();
    leaf.distinguished_name.push(DnType::CommonName, name);
    leaf.extended_key_usages = vec![if client {
        ExtendedKeyUsagePurpose::ClientAuth
    } else {
        ExtendedKeyUsagePurpose::ServerAuth
    }];
    let key = KeyPair::generate().unwrap();
    let cert = leaf.signed_by(&key, &ca).unwrap();
    Pki {
        ca: ca.pem(),
        cert: cert.pem(),
        key: key.serialize_pem(),
    }
}

fn https_client(ca: &str, identity: Option<&Pki>) -> reqwest::Client {
    let mut b = reqwest::Client::builder()
        .use_rustls_tls()
        .tls_built_in_root_certs(false)
        .add_root_certificate(reqwest::Certificate::from_pem(ca.as_bytes()).unwrap());
    if let Some(id) = identity {
        let pem = format!("{}{}", id.cert, id.key);
        b = b.identity(reqwest::Identity::from_pem(pem.as_bytes()).unwrap());
    }
    b.build().unwrap()
}

async fn tls_channel(addr: &str, ca: &str, identity: Option<&Pki>) -> Result<Channel, String> {
    let mut tls = ClientTlsConfig::new()
        .ca_certificate(Certificate::from_pem(ca))
        .domain_name("localhost");
    if let Some(id) = identity {
        tls = tls.identity(Identity::from_pem(&id.cert, &id.key));
    }
    Channel::from_shared(format!("https://{addr}"))
        .unwrap()
        .tls_config(tls)
        .map_err(|e| e.to_string())?
        .connect()
        .await
        .map_err(|e| format!("{e:?}"))
}

/// A server on `dir`'s cert.pem and key.pem, with `client_ca` (a file there) for mutual TLS.
fn tls_server(dir: &std::path::Path, client_ca: Option<&str>) -> Server {
    let file = |n: &str| dir.join(n).to_str().unwrap().to_string();
    let mut args = vec![
        "--tls-cert".to_string(),
        file("cert.pem"),
        "--tls-key".into(),
        file("key.pem"),
    ];
    if let Some(ca) = client_ca {
        args.extend(["--tls-client-ca".to_string(), file(ca)]);
    }
    Server::start(
        &["polygon.onnx"],
        &args.iter().map(String::as_str).collect::<Vec<_>>(),
    )
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tls_and_mutual_tls_with_real_clients_and_certificate_rotation() {
    let dir = tempfile::tempdir().unwrap();
    let path = |n: &str| dir.path().join(n).to_str().unwrap().to_string();
    let one = pki("one", false);
    std::fs::write(path("cert.pem"), &one.cert).unwrap();
    std::fs::write(path("key.pem"), &one.key).unwrap();
    std::fs::write(path("ca.pem"), &one.ca).unwrap();
    let srv = tls_server(dir.path(), None);
    let https = https_client(&one.ca, None);
    let base = format!("https://{}", srv.http);
    srv.wait_ready_at(&https, &base).await;
    // HTTPS over HTTP/2 (ALPN) and HTTP/1.1, a real request.
    let r = https
        .post(format!("{base}/v1/models/polygon/frames"))
        .multipart(frame_form())
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(r.version(), reqwest::Version::HTTP_2);
    let h1 = reqwest::Client::builder()
        .use_rustls_tls()
        .tls_built_in_root_certs(false)
        .add_root_certificate(reqwest::Certificate::from_pem(one.ca.as_bytes()).unwrap())
        .http1_only()
        .build()
        .unwrap();
    let r = h1.get(format!("{base}/v1/models")).send().await.unwrap();
    assert_eq!(
        (r.status(), r.version()),
        (reqwest::StatusCode::OK, reqwest::Version::HTTP_11)
    );
    // Plain HTTP to the TLS port gets no answer.
    assert!(
        reqwest::get(format!("http://{}/health/ready", srv.http))
            .await
            .is_err()
    );
    // curl, as the README shows it.
    let out = std::process::Command::new("curl")
        .args(["-sS", "--fail", "--cacert", &path("ca.pem")])
        .arg(format!(
            "https://localhost:{}/v1/models",
            srv.http.rsplit(':').next().unwrap()
        ))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let listed: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(listed["models"][0]["name"], "polygon");
    // gRPC over TLS: a tonic channel.
    let ch = tls_channel(&srv.grpc, &one.ca, None).await.unwrap();
    let r = pb::detector_client::DetectorClient::new(ch)
        .detect_frames(grpc_frames("polygon"))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.cameras.len(), 2);

    // Rotation: new files under the same names, SIGHUP; new connections get the new
    // certificate, which only the new CA verifies.
    let two = pki("two", false);
    std::fs::write(path("cert.pem"), &two.cert).unwrap();
    std::fs::write(path("key.pem"), &two.key).unwrap();
    srv.hangup();
    srv.wait_log("TLS certificate reloaded").await;
    let r = https_client(&two.ca, None)
        .get(format!("{base}/v1/models"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let old = https_client(&one.ca, None)
        .get(format!("{base}/v1/models"))
        .send()
        .await;
    assert!(old.is_err(), "the old CA still verifies: {old:?}");
    assert!(tls_channel(&srv.grpc, &two.ca, None).await.is_ok());
    // A broken set of files keeps the certificate in force.
    std::fs::write(path("key.pem"), "not a key").unwrap();
    srv.hangup();
    srv.wait_log("TLS reload failed").await;
    let r = https_client(&two.ca, None)
        .get(format!("{base}/health/ready"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    drop(srv);

    // Mutual TLS: a client without a certificate signed by --tls-client-ca is refused in the
    // handshake, over HTTPS and gRPC alike.
    let clients = pki("clients", true);
    std::fs::write(path("key.pem"), &two.key).unwrap();
    std::fs::write(path("clients.pem"), &clients.ca).unwrap();
    let srv = tls_server(dir.path(), Some("clients.pem"));
    let base = format!("https://{}", srv.http);
    let with_cert = https_client(&two.ca, Some(&clients));
    srv.wait_ready_at(&with_cert, &base).await;
    let r = with_cert
        .get(format!("{base}/v1/models"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let without = https_client(&two.ca, None)
        .get(format!("{base}/v1/models"))
        .send()
        .await;
    assert!(
        without.is_err(),
        "a client without a certificate got in: {without:?}"
    );
    // A certificate from another CA is no better.
    let stranger = pki("stranger", true);
    let other = https_client(&two.ca, Some(&stranger))
        .get(format!("{base}/v1/models"))
        .send()
        .await;
    assert!(other.is_err(), "a stranger's certificate got in: {other:?}");
    let ch = tls_channel(&srv.grpc, &two.ca, Some(&clients))
        .await
        .unwrap();
    let listed = pb::detector_client::DetectorClient::new(ch)
        .list_models(pb::ListModelsRequest {})
        .await
        .unwrap();
    assert_eq!(listed.into_inner().models.len(), 1);
    let refused = match tls_channel(&srv.grpc, &two.ca, None).await {
        Err(_) => true,
        Ok(ch) => pb::detector_client::DetectorClient::new(ch)
            .list_models(pb::ListModelsRequest {})
            .await
            .is_err(),
    };
    assert!(refused, "a gRPC client without a certificate got an answer");
}

/// Replaces a file the way deployments do: write beside it, then rename over it.
fn replace(path: &std::path::Path, bytes: &[u8]) {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).unwrap();
    std::fs::rename(&tmp, path).unwrap();
}

async fn reload(c: &reqwest::Client, admin: &str) -> Value {
    let r = c
        .post(format!("http://{admin}/admin/reload"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    r.json().await.unwrap()
}

fn outcome<'a>(report: &'a Value, model: &str) -> &'a Value {
    report["models"]
        .as_array()
        .unwrap()
        .iter()
        .find(|o| o["model"] == model)
        .unwrap_or_else(|| panic!("{model} not in {report}"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hot_reload_under_load_swaps_versions_with_no_failed_request() {
    let srv = Server::start(
        &["polygon.onnx", "box.onnx"],
        &["--admin", "127.0.0.1:0", "--grpc-reflection", "false"],
    );
    srv.wait_ready().await;
    let c = reqwest::Client::new();
    let base = format!("http://{}", srv.http);
    // The admin port has the metrics; the public one no longer does.
    assert_eq!(
        c.get(format!("{base}/metrics"))
            .send()
            .await
            .unwrap()
            .status(),
        404
    );
    let v1 = common::send_json(c.get(format!("{base}/v1/models/polygon"))).await["version"]
        .as_str()
        .unwrap()
        .to_string();
    let metrics = common::get_text(format!("http://{}/metrics", srv.admin)).await;
    common::assert_metric(
        &metrics,
        &format!("fisheyedet_model_version{{model=\"polygon\",version=\"{v1}\"}} 1"),
    );
    // Reflection is off.
    let (code, _) = common::raw_grpc(
        &srv.grpc,
        "grpc.reflection.v1.ServerReflection/ServerReflectionInfo",
        &[],
    )
    .await;
    assert_eq!(code, "12", "reflection answered");

    // Load for the whole test: frame sets over HTTP and gRPC, and a readiness probe.
    let stop = Arc::new(AtomicBool::new(false));
    let http_load = {
        let (stop, c, base) = (stop.clone(), c.clone(), base.clone());
        tokio::spawn(async move {
            let mut seen = Vec::new();
            while !stop.load(Ordering::Relaxed) {
                let r = c
                    .post(format!("{base}/v1/models/polygon/frames"))
                    .multipart(frame_form())
                    .send()
                    .await
                    .unwrap();
                let status = r.status().as_u16();
                let v = r
                    .headers()
                    .get("x-model-version")
                    .map(|v| v.to_str().unwrap().to_string());
                seen.push((status, v.unwrap_or_default()));
            }
            seen
        })
    };
    let grpc_load = {
        let (stop, addr) = (stop.clone(), srv.grpc.clone());
        tokio::spawn(async move {
            let mut client = common::grpc_client(addr).await;
            let mut seen = Vec::new();
            while !stop.load(Ordering::Relaxed) {
                let r = client.detect_frames(grpc_frames("polygon")).await;
                seen.push(
                    r.map(|r| r.into_inner().model_version)
                        .map_err(|e| e.to_string()),
                );
            }
            seen
        })
    };
    let probe = {
        let (stop, c, base) = (stop.clone(), c.clone(), base.clone());
        tokio::spawn(async move {
            let (mut ok, mut not) = (0, 0);
            while !stop.load(Ordering::Relaxed) {
                match c.get(format!("{base}/health/ready")).send().await {
                    Ok(r) if r.status() == 200 => ok += 1,
                    _ => not += 1,
                }
                tokio::time::sleep(Duration::from_millis(5)).await;
            }
            (ok, not)
        })
    };
    tokio::time::sleep(Duration::from_millis(500)).await;

    // 1. A changed graph: loaded beside, swapped in.
    let polygon = srv.models().join("polygon.onnx");
    replace(&polygon, &read(&fixture("ellipse.onnx")));
    let report = reload(&c, &srv.admin).await;
    let o = outcome(&report, "polygon");
    assert_eq!(o["action"], "updated", "{report}");
    assert_eq!(o["previous"], v1.as_str());
    let v2 = o["version"].as_str().unwrap().to_string();
    assert_ne!(v2, v1);
    assert_eq!(outcome(&report, "box")["action"], "unchanged");
    let info = common::send_json(c.get(format!("{base}/v1/models/polygon"))).await;
    assert_eq!(
        (info["version"].as_str(), info["representation"].as_str()),
        (Some(v2.as_str()), Some("ellipse"))
    );
    // The old version drained, then its session was dropped with its worker.
    srv.wait_log_all(&["inference worker stopped", &format!("\"version\":\"{v1}\"")])
        .await;
    assert!(info["loaded_at"].as_str().unwrap().ends_with('Z'));
    tokio::time::sleep(Duration::from_millis(500)).await;

    // 2. A broken replacement: the old version serves on, the failure shows.
    replace(&polygon, b"this is not an ONNX graph");
    let report = reload(&c, &srv.admin).await;
    let o = outcome(&report, "polygon");
    assert_eq!(o["action"], "failed", "{report}");
    assert_eq!(o["previous"], v2.as_str());
    let info = common::send_json(c.get(format!("{base}/v1/models/polygon"))).await;
    assert_eq!(info["version"], v2.as_str());
    assert_eq!(info["state"], "ready");
    assert_eq!(info["rejected"]["version"], o["version"]);
    assert!(
        !info["rejected"]["reason"].as_str().unwrap().contains('/'),
        "a path in {info}"
    );
    // The same broken bytes are not tried again.
    let again = reload(&c, &srv.admin).await;
    assert_eq!(outcome(&again, "polygon")["action"], "unchanged", "{again}");
    tokio::time::sleep(Duration::from_millis(500)).await;

    // 3. A removed graph leaves the list; its requests are 404.
    std::fs::remove_file(srv.models().join("box.onnx")).unwrap();
    let report = reload(&c, &srv.admin).await;
    assert_eq!(outcome(&report, "box")["action"], "removed", "{report}");
    let r = c.get(format!("{base}/v1/models/box")).send().await.unwrap();
    assert_eq!(r.status(), 404);

    // 4. A new graph by SIGHUP.
    std::fs::copy(fixture("oriented_box.onnx"), srv.models().join("obox.onnx")).unwrap();
    srv.hangup();
    let t0 = Instant::now();
    loop {
        let r = c
            .get(format!("{base}/v1/models/obox"))
            .send()
            .await
            .unwrap();
        if r.status() == 200 && r.json::<Value>().await.unwrap()["ready"] == true {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(60), "obox never served");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    // A good graph again replaces the broken one's record.
    replace(&polygon, &read(&fixture("polygon.onnx")));
    let report = reload(&c, &srv.admin).await;
    assert_eq!(
        outcome(&report, "polygon")["version"],
        v1.as_str(),
        "{report}"
    );
    tokio::time::sleep(Duration::from_millis(300)).await;

    stop.store(true, Ordering::Relaxed);
    let http_seen = http_load.await.unwrap();
    let grpc_seen = grpc_load.await.unwrap();
    let (ready, not_ready) = probe.await.unwrap();
    let failed: Vec<_> = http_seen.iter().filter(|(s, _)| *s != 200).collect();
    assert!(failed.is_empty(), "failed HTTP requests: {failed:?}");
    let failed: Vec<_> = grpc_seen.iter().filter(|r| r.is_err()).collect();
    assert!(failed.is_empty(), "failed gRPC calls: {failed:?}");
    assert_eq!(not_ready, 0, "readiness dropped ({ready} ready probes)");
    for v in [&v1, &v2] {
        assert!(
            http_seen.iter().any(|(_, s)| s == v),
            "no HTTP answer from {v}"
        );
        assert!(
            grpc_seen.iter().any(|r| r.as_ref().is_ok_and(|s| s == v)),
            "no gRPC answer from {v}"
        );
    }
    eprintln!(
        "reload under load: {} HTTP sets, {} gRPC sets, {ready} readiness probes, none failed",
        http_seen.len(),
        grpc_seen.len()
    );
    let metrics = common::get_text(format!("http://{}/metrics", srv.admin)).await;
    for line in [
        "fisheyedet_model_reloads_total{model=\"polygon\",result=\"updated\"} 2",
        "fisheyedet_model_reloads_total{model=\"polygon\",result=\"failed\"} 1",
        "fisheyedet_model_reloads_total{model=\"box\",result=\"removed\"} 1",
        "fisheyedet_model_reloads_total{model=\"obox\",result=\"added\"} 1",
    ] {
        common::assert_metric(&metrics, line);
    }
    let admin: Value = common::send_json(c.get(format!("http://{}/admin/models", srv.admin))).await;
    assert_eq!(admin.as_array().unwrap().len(), 2, "{admin}");
    assert!(!srv.panicked());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn watch_models_notices_graphs_added_and_removed() {
    let srv = Server::start(
        &["polygon.onnx"],
        &["--watch-models", "--watch-interval-s", "0.2"],
    );
    srv.wait_ready().await;
    let c = reqwest::Client::new();
    let url = format!("http://{}/v1/models/box", srv.http);
    assert_eq!(c.get(&url).send().await.unwrap().status(), 404);
    std::fs::copy(fixture("box.onnx"), srv.models().join("box.onnx")).unwrap();
    let t0 = Instant::now();
    loop {
        let r = c.get(&url).send().await.unwrap();
        if r.status() == 200 && r.json::<Value>().await.unwrap()["ready"] == true {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(60), "box never served");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    std::fs::remove_file(srv.models().join("box.onnx")).unwrap();
    let t0 = Instant::now();
    while c.get(&url).send().await.unwrap().status() != 404 {
        assert!(t0.elapsed() < Duration::from_secs(30), "box never removed");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn browser_origins_are_refused_unless_listed() {
    let png = read(&fixture("white.png"));
    let post = |c: &reqwest::Client, base: &str, origin: &str| {
        c.post(format!("{base}/v1/models/polygon/detect"))
            .header("origin", origin)
            .header("content-type", "image/png")
            .body(png.clone())
            .send()
    };
    let c = reqwest::Client::new();
    // No --cors-origin: a page's POST is refused, reads get no CORS headers.
    let srv = Server::start(&["polygon.onnx"], &[]);
    srv.wait_ready().await;
    let base = format!("http://{}", srv.http);
    let r = post(&c, &base, "https://evil.example").await.unwrap();
    assert_eq!(r.status(), 403);
    let body: Value = r.json().await.unwrap();
    assert_eq!(body["error"]["code"], "origin_not_allowed");
    let r = c
        .get(format!("{base}/v1/models"))
        .header("origin", "https://evil.example")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    assert!(r.headers().get("access-control-allow-origin").is_none());
    // Tools that send no Origin are not affected.
    let r = c
        .post(format!("{base}/v1/models/polygon/detect"))
        .header("content-type", "image/png")
        .body(png.clone())
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    // The server's own origin (the page at /ui) passes; the same host under another port or
    // name does not.
    let r = post(&c, &base, &base).await.unwrap();
    assert_eq!(r.status(), 200);
    let port = srv.http.rsplit(':').next().unwrap().parse::<u16>().unwrap();
    for other in [
        format!("http://127.0.0.1:{}", port.wrapping_add(1)),
        format!("http://localhost:{port}"),
        format!("{base}.evil.example"),
    ] {
        let r = post(&c, &base, &other).await.unwrap();
        assert_eq!(r.status(), 403, "{other}");
    }
    drop(srv);

    // --cors-origin: that origin passes, with CORS headers and a pre-flight; others do not.
    let srv = Server::start(
        &["polygon.onnx"],
        &["--cors-origin", "https://fleet.example"],
    );
    srv.wait_ready().await;
    let base = format!("http://{}", srv.http);
    let pre = c
        .request(
            reqwest::Method::OPTIONS,
            format!("{base}/v1/models/polygon/frames"),
        )
        .header("origin", "https://fleet.example")
        .header("access-control-request-method", "POST")
        .header("access-control-request-headers", "authorization")
        .send()
        .await
        .unwrap();
    assert_eq!(pre.status(), 200);
    assert_eq!(
        pre.headers()["access-control-allow-origin"],
        "https://fleet.example"
    );
    let r = post(&c, &base, "https://fleet.example").await.unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(
        r.headers()["access-control-allow-origin"],
        "https://fleet.example"
    );
    assert!(
        r.headers()["access-control-expose-headers"]
            .to_str()
            .unwrap()
            .contains("x-model-version")
    );
    let r = post(&c, &base, "https://evil.example").await.unwrap();
    assert_eq!(r.status(), 403);
}
