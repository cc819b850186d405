//! Helpers shared by the integration tests.
#![allow(dead_code)]

pub mod process;

use std::path::{Path, PathBuf};
use std::process::Command;

pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

pub fn fixture(name: &str) -> PathBuf {
    root().join("tests").join("fixtures").join(name)
}

pub fn read(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The synthetic fixture frame of a camera (FV, MVL, MVR, RV): `synth_fv_1280x966.jpg`, ….
pub fn synth_frame(camera: &str) -> Vec<u8> {
    read(&fixture(&format!(
        "synth_{}_1280x966.jpg",
        camera.to_lowercase()
    )))
}

/// The Python of the test virtualenv (made by scripts/setup-python.sh); `FISHEYEDET_PYTHON`
/// overrides it. Cross-checks need it: a missing one fails the test rather than skipping it.
pub fn python() -> PathBuf {
    let p = std::env::var_os("FISHEYEDET_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join(".venv").join("bin").join("python"));
    assert!(
        p.is_file(),
        "{} not found: run ./scripts/setup-python.sh (or ./scripts/test.sh) first",
        p.display()
    );
    p
}

/// Runs a cross-check script with the test Python and asserts it succeeded; returns stdout.
pub fn run_python(script: &str, args: &[&Path]) -> String {
    run_python_file(&root().join("tests").join("crosscheck").join(script), args)
}

/// [`run_python`] for any script of the repository (e.g. under `scripts/`).
pub fn run_python_file(script: &Path, args: &[&Path]) -> String {
    let out = Command::new(python())
        .arg(script)
        .args(args)
        .output()
        .expect("python runs");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&out.stderr);
    let name = script.display();
    assert!(out.status.success(), "{name} failed:\n{stdout}\n{stderr}");
    stdout
}

/// A tiny deterministic generator (xorshift64*) so randomised cases are reproducible without a
/// dependency.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    /// Uniform in 0..n (0 when n is 0).
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n.max(1) as u64) as usize
    }
    /// Uniform in [lo, hi).
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * ((self.next_u64() >> 11) as f64 / (1u64 << 53) as f64)
    }
}

/// A server on 127.0.0.1:0 serving copies of the named fixture graphs (from tests/fixtures/),
/// ready (every graph loaded or failed) when this returns.
pub async fn serve_fixtures(
    graphs: &[&str],
    tweak: impl FnOnce(&mut fisheyedet::server::config::ServeConfig),
) -> (fisheyedet::server::Running, tempfile::TempDir) {
    let dir = tempfile::tempdir().unwrap();
    for g in graphs {
        std::fs::copy(fixture(g), dir.path().join(g)).unwrap();
    }
    let mut config = fisheyedet::server::config::ServeConfig {
        models: dir.path().to_path_buf(),
        http: "127.0.0.1:0".parse().unwrap(),
        grpc: "127.0.0.1:0".parse().unwrap(),
        max_batch: 8,
        max_queue_delay: std::time::Duration::from_millis(5),
        max_queue: 64,
        intra_threads: 1,
        sessions_per_model: 1,
        preprocess_threads: 2,
        max_body_bytes: 1 << 20,
        jpeg_dct_scaling: true,
        shutdown_timeout: std::time::Duration::from_secs(20),
        ..fisheyedet::server::config::ServeConfig::defaults()
    };
    tweak(&mut config);
    let running = fisheyedet::server::Running::start(config).await.unwrap();
    let t0 = std::time::Instant::now();
    while running
        .service
        .models()
        .iter()
        .any(|m| m.state() == fisheyedet::server::registry::ModelState::Loading)
    {
        assert!(t0.elapsed().as_secs() < 60, "models did not load in 60 s");
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
    (running, dir)
}

/// What the library itself finds in a fixture image with a fixture graph, default options (the
/// reference a server's answers must equal).
pub fn library_detections(
    graph: &str,
    image: &str,
) -> Vec<fisheyedet::engine::detection::Detection> {
    use fisheyedet::engine::model::{Model, SessionOptions};
    let opts = SessionOptions {
        intra_threads: 1,
        ..Default::default()
    };
    let model = Model::load(fixture(graph), &opts).unwrap();
    detections_of(model, &read(&fixture(image)))
}

/// One encoded image through `model` with default options, by the server's own path (JPEGs at
/// a reduced DCT scale where it fits).
pub fn detections_of(
    model: fisheyedet::engine::model::Model,
    bytes: &[u8],
) -> Vec<fisheyedet::engine::detection::Detection> {
    use fisheyedet::engine::options::DetectOptions;
    use fisheyedet::engine::pipeline::Pipeline;
    use fisheyedet::engine::preprocess::DEFAULT_LIMITS;
    let (mut res, _) = Pipeline::new(model)
        .detect_encoded(&[bytes], DEFAULT_LIMITS, true, &DetectOptions::default())
        .unwrap();
    res.remove(0).detections
}

/// Asserts that the Prometheus text `metrics` has the sample `line`; on failure shows the
/// samples of the same metric.
pub fn assert_metric(metrics: &str, line: &str) {
    let name = line.split(['{', ' ']).next().unwrap_or(line);
    assert!(
        metrics.contains(line),
        "no {line:?} in:\n{}",
        metrics
            .lines()
            .filter(|l| l.starts_with(name))
            .collect::<Vec<_>>()
            .join("\n")
    );
}

/// The body of `GET url` as text.
pub async fn get_text(url: String) -> String {
    reqwest::get(url).await.unwrap().text().await.unwrap()
}

/// Asserts that a client's made-up model names (containing `filler`) became no metric label
/// and that the requests were counted under `_unknown` as `counted`.
pub fn assert_unknown_names_counted(
    running: &fisheyedet::server::Running,
    filler: &str,
    counted: &str,
) {
    let metrics = running.service.metrics.render();
    assert!(!metrics.contains(filler), "a client's name became a label");
    assert_metric(&metrics, counted);
}

/// Sends a request and reads its JSON body.
pub async fn send_json(rb: reqwest::RequestBuilder) -> serde_json::Value {
    rb.send().await.unwrap().json().await.unwrap()
}

/// One unary gRPC call with a hand-made message body, over plain HTTP/2; returns grpc-status.
pub async fn raw_grpc(addr: &str, method: &str, message: &[u8]) -> (String, String) {
    let c = reqwest::Client::builder()
        .http2_prior_knowledge()
        .build()
        .unwrap();
    let mut body = Vec::with_capacity(message.len() + 5);
    body.push(0);
    body.extend_from_slice(&(message.len() as u32).to_be_bytes());
    body.extend_from_slice(message);
    let r = c
        .post(format!("http://{addr}/{method}"))
        .header("content-type", "application/grpc")
        .header("te", "trailers")
        .body(body)
        .send()
        .await
        .unwrap();
    // An error before any response message comes as headers only ("trailers-only").
    let h = |k: &str| {
        r.headers()
            .get(k)
            .map(|v| v.to_str().unwrap().to_string())
            .unwrap_or_default()
    };
    (h("grpc-status"), percent_decode(&h("grpc-message")))
}

/// grpc-message is percent-encoded (gRPC over HTTP/2 spec).
pub fn percent_decode(s: &str) -> String {
    let b = s.as_bytes();
    let (mut out, mut i) = (Vec::new(), 0);
    while i < b.len() {
        let hex = b
            .get(i + 1..i + 3)
            .and_then(|h| std::str::from_utf8(h).ok());
        match (b[i], hex.and_then(|h| u8::from_str_radix(h, 16).ok())) {
            (b'%', Some(v)) => {
                out.push(v);
                i += 3;
            }
            (c, _) => {
                out.push(c);
                i += 1;
            }
        }
    }
    String::from_utf8_lossy(&out).into_owned()
}

/// An image encoded as PNG.
pub fn encode_png(img: impl Into<image::DynamicImage>) -> Vec<u8> {
    let mut out = std::io::Cursor::new(Vec::new());
    img.into()
        .write_to(&mut out, image::ImageFormat::Png)
        .unwrap();
    out.into_inner()
}

/// A `fisheyedet.v1` gRPC client connected to `addr`.
pub async fn grpc_client(
    addr: impl std::fmt::Display,
) -> fisheyedet::server::grpc::pb::detector_client::DetectorClient<tonic::transport::Channel> {
    fisheyedet::server::grpc::pb::detector_client::DetectorClient::connect(format!("http://{addr}"))
        .await
        .unwrap()
}

/// One encoded fixture image through `graph` with default options and tiled detection
/// (`tiles`, e.g. "2x2"), by the library's own path.
pub fn library_tiled(
    graph: &str,
    image: &str,
    tiles: &str,
) -> Vec<fisheyedet::engine::detection::Detection> {
    library_tiled_bytes(&fixture(graph), &read(&fixture(image)), tiles)
}

/// [`library_tiled`] of an encoded image's bytes through the graph at `graph`.
pub fn library_tiled_bytes(
    graph: &std::path::Path,
    bytes: &[u8],
    tiles: &str,
) -> Vec<fisheyedet::engine::detection::Detection> {
    use fisheyedet::engine::model::{Model, SessionOptions};
    use fisheyedet::engine::options::DetectOptions;
    use fisheyedet::engine::pipeline::Pipeline;
    use fisheyedet::engine::preprocess::DEFAULT_LIMITS;
    let opts = SessionOptions {
        intra_threads: 1,
        ..Default::default()
    };
    let model = Model::load(graph, &opts).unwrap();
    let (mut res, _) = Pipeline::new(model)
        .detect_tiled_encoded(
            &[bytes],
            DEFAULT_LIMITS,
            tiles.parse().unwrap(),
            &DetectOptions::default(),
        )
        .unwrap();
    res.remove(0).detections
}

/// Detections as the server's JSON answer holds them: through the JSON text (f32 scores as
/// written), so a library answer compares equal to a served one.
pub fn as_served(d: &[fisheyedet::engine::detection::Detection]) -> serde_json::Value {
    serde_json::from_str(&serde_json::to_string(d).unwrap()).unwrap()
}

/// A multipart part holding a fixture image, named by its file.
pub fn part(image: &str) -> reqwest::multipart::Part {
    reqwest::multipart::Part::bytes(read(&fixture(image))).file_name(image.to_string())
}

/// An error answer's HTTP status, `error.code` and `error.message`.
pub async fn error_code(resp: reqwest::Response) -> (u16, String, String) {
    let status = resp.status().as_u16();
    let body: serde_json::Value = resp.json().await.unwrap();
    (
        status,
        body["error"]["code"]
            .as_str()
            .unwrap_or("<no code>")
            .to_string(),
        body["error"]["message"].as_str().unwrap_or("").to_string(),
    )
}
