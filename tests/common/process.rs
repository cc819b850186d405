//! `fisheyedet serve` as its own process (the real binary), on loopback ports it picks, with
//! copies of fixture graphs in a folder of its own; its log lines are kept.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde_json::Value;

use super::fixture;

pub struct Server {
    pub child: Child,
    pub http: String,
    pub grpc: String,
    /// The admin address, when --admin was given.
    pub admin: String,
    pub log: Arc<Mutex<Vec<String>>>,
    dir: tempfile::TempDir,
}

impl Server {
    pub fn start(graphs: &[&str], args: &[&str]) -> Server {
        Self::start_with_env(graphs, args, &[])
    }

    /// [`Server::start`] with environment variables set for it.
    pub fn start_with_env(graphs: &[&str], args: &[&str], env: &[(&str, &str)]) -> Server {
        let paths: Vec<_> = graphs.iter().map(|g| fixture(g)).collect();
        Self::start_from(&paths, args, env)
    }

    /// [`Server::start_with_env`] on copies of any graph files (e.g. the bundled `models/`).
    pub fn start_from(
        graphs: &[std::path::PathBuf],
        args: &[&str],
        env: &[(&str, &str)],
    ) -> Server {
        let dir = tempfile::tempdir().unwrap();
        for g in graphs {
            std::fs::copy(g, dir.path().join(g.file_name().unwrap())).unwrap();
        }
        let mut child = Command::new(env!("CARGO_BIN_EXE_fisheyedet"))
            .args(["serve", "--http", "127.0.0.1:0", "--grpc", "127.0.0.1:0"])
            .args(["--log-format", "json", "--sessions-per-model", "1"])
            .args(args)
            .arg("--models")
            .arg(dir.path())
            .envs(env.iter().copied())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
        let (http, grpc, admin) = loop {
            let line = lines
                .next()
                .expect("serve exited before listening")
                .unwrap();
            let v: Value = serde_json::from_str(&line).unwrap_or_else(|e| panic!("{e}: {line}"));
            if v["fields"]["message"] == "listening" {
                let f = &v["fields"];
                let s = |k: &str| f[k].as_str().unwrap_or_default().to_string();
                break (s("http"), s("grpc"), s("admin"));
            }
        };
        let log = Arc::new(Mutex::new(Vec::new()));
        let keep = log.clone();
        std::thread::spawn(move || {
            for l in lines.map_while(Result::ok) {
                keep.lock().unwrap().push(l);
            }
        });
        Server {
            child,
            http,
            grpc,
            admin,
            log,
            dir,
        }
    }

    /// The models folder it serves.
    pub fn models(&self) -> &Path {
        self.dir.path()
    }

    /// Waits until `/health/ready` answers 200 over `client` at `base` (scheme://host:port).
    pub async fn wait_ready_at(&self, client: &reqwest::Client, base: &str) {
        let t0 = Instant::now();
        loop {
            let r = client.get(format!("{base}/health/ready")).send().await;
            if r.is_ok_and(|r| r.status() == 200) {
                return;
            }
            assert!(t0.elapsed() < Duration::from_secs(60), "never ready");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    pub async fn wait_ready(&self) {
        let base = format!("http://{}", self.http);
        self.wait_ready_at(&reqwest::Client::new(), &base).await;
    }

    /// Peak resident memory so far (VmHWM), in MB.
    pub fn peak_rss_mb(&self) -> f64 {
        status_kb(self.child.id(), "VmHWM:") / 1024.0
    }

    pub fn panicked(&self) -> bool {
        self.log
            .lock()
            .unwrap()
            .iter()
            .any(|l| l.contains("panicked"))
    }

    /// Sends SIGHUP (reload).
    pub fn hangup(&self) {
        let ok = Command::new("kill")
            .args(["-HUP", &self.child.id().to_string()])
            .status()
            .unwrap()
            .success();
        assert!(ok, "kill -HUP failed");
    }

    /// Waits until a log line contains `needle`.
    pub async fn wait_log(&self, needle: &str) {
        self.wait_log_all(&[needle]).await;
    }

    /// Waits until one log line contains all of `needles`.
    pub async fn wait_log_all(&self, needles: &[&str]) {
        let t0 = Instant::now();
        let found = |l: &String| needles.iter().all(|n| l.contains(n));
        while !self.log.lock().unwrap().iter().any(found) {
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "no log line with {needles:?}"
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

pub fn status_kb(pid: u32, key: &str) -> f64 {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    let line = s.lines().find(|l| l.starts_with(key)).unwrap();
    line.split_whitespace().nth(1).unwrap().parse().unwrap()
}
