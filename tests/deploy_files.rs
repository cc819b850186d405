//! The deployment files agree with the service they deploy: every metric the Grafana dashboard
//! queries is one the running server exports, and the probes, ports and paths in the
//! Dockerfile, compose, Prometheus and Kubernetes files are the ones the server serves.

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use std::collections::BTreeSet;

fn file(path: &str) -> String {
    std::fs::read_to_string(common::root().join(path)).unwrap_or_else(|e| panic!("{path}: {e}"))
}

/// `fisheyedet_…` names in a text, with histogram suffixes removed.
fn metric_names(text: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let mut rest = text;
    while let Some(i) = rest.find("fisheyedet_") {
        let tail = &rest[i..];
        let end = tail
            .find(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
            .unwrap_or(tail.len());
        let name = &tail[..end];
        let base = ["_bucket", "_sum", "_count"]
            .iter()
            .find_map(|s| name.strip_suffix(s))
            .unwrap_or(name);
        out.insert(base.to_string());
        rest = &tail[end..];
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_dashboard_queries_only_metrics_the_server_exports() {
    let (srv, _dir) = common::serve_fixtures(&["box.onnx"], |_| {}).await;
    let base = format!("http://{}", srv.http);
    // One request so every family has a sample.
    reqwest::Client::new()
        .post(format!("{base}/v1/models/box/detect"))
        .body(common::read(&common::fixture("white.png")))
        .send()
        .await
        .unwrap();
    let exported = metric_names(
        &reqwest::get(format!("{base}/metrics"))
            .await
            .unwrap()
            .text()
            .await
            .unwrap(),
    );
    let queried = metric_names(&file("docker/grafana/dashboards/fisheyedet.json"));
    assert!(queried.len() >= 8, "{queried:?}");
    let missing: Vec<_> = queried.difference(&exported).collect();
    assert!(
        missing.is_empty(),
        "the dashboard queries metrics the server does not export: {missing:?}"
    );
    let _: serde_json::Value =
        serde_json::from_str(&file("docker/grafana/dashboards/fisheyedet.json")).unwrap();
    srv.shutdown().await;
}

#[test]
fn ports_probes_and_paths_match_the_server() {
    let dockerfile = file("docker/Dockerfile");
    assert!(dockerfile.contains("EXPOSE 8080 50051 9090"));
    assert!(dockerfile.contains("http://127.0.0.1:8080/health/live"));
    assert!(dockerfile.contains("USER 10001:10001"));
    // The image's library is the one install-ort.sh pins.
    assert!(dockerfile.contains(fisheyedet::engine::runtime::ORT_LIBRARY));
    let k8s = file("docker/k8s/deployment.yaml");
    for needle in [
        "path: /health/ready",
        "path: /health/live",
        "containerPort: 8080",
        "containerPort: 50051",
        "runAsUser: 10001",
        "seccompProfile: {type: RuntimeDefault}",
        "automountServiceAccountToken: false",
        // Metrics are scraped on the admin port the deployment sets.
        "prometheus.io/port: \"9090\"",
        "{name: FISHEYEDET_ADMIN, value: \"0.0.0.0:9090\"}",
        "containerPort: 9090",
        // The keys and the certificate come from the two Secrets.
        "secretName: fisheyedet-api-keys",
        "secretName: fisheyedet-tls",
        "scheme: HTTPS",
    ] {
        assert!(k8s.contains(needle), "deployment.yaml lacks {needle}");
    }
    // The GPU image and deployment (issue 16).
    let gpu_dockerfile = file("docker/Dockerfile.gpu");
    for needle in [
        "install-ort.sh --gpu",
        "FROM nvidia/cuda:13",
        "cudnn",
        "libnvinfer10",
        "USER 10001:10001",
        "EXPOSE 8080 50051 9090",
        "FISHEYEDET_EXECUTION_PROVIDERS=cuda",
        "COPY --from=build /src/.ort-gpu/ /opt/fisheyedet/lib/",
        fisheyedet::engine::runtime::ORT_LIBRARY,
    ] {
        assert!(
            gpu_dockerfile.contains(needle),
            "Dockerfile.gpu lacks {needle}"
        );
    }
    let gpu_k8s = file("docker/k8s/gpu/deployment.yaml");
    for needle in [
        "name: fisheyedet\n",
        "image: fisheyedet-gpu:latest",
        "nvidia.com/gpu: 1}",
        "{name: FISHEYEDET_EXECUTION_PROVIDERS, value: \"tensorrt,cuda\"}",
        "{name: FISHEYEDET_TRT_CACHE, value: /var/cache/fisheyedet/trt}",
        "{name: trt-cache, mountPath: /var/cache/fisheyedet/trt}",
        "readOnlyRootFilesystem: true",
        "key: nvidia.com/gpu",
    ] {
        assert!(
            gpu_k8s.contains(needle),
            "gpu/deployment.yaml lacks {needle}"
        );
    }
    assert!(file("docker/k8s/secret.yaml").contains("name: fisheyedet-api-keys"));
    assert!(file("docker/k8s/tls-secret.yaml").contains("type: kubernetes.io/tls"));
    let prometheus = file("docker/prometheus.yml");
    assert!(prometheus.contains("metrics_path: /metrics"));
    // compose's Prometheus scrapes the admin port compose gives fisheyedet.
    assert!(prometheus.contains("fisheyedet:9091"));
    assert!(file("docker/compose.yaml").contains("FISHEYEDET_ADMIN: \"0.0.0.0:9091\""));
    assert!(file("docker/compose.yaml").contains("\"8080:8080\""));
    // The env variables the image and the deployment set are flags `serve` reads.
    let help = std::process::Command::new(env!("CARGO_BIN_EXE_fisheyedet"))
        .args(["serve", "--help"])
        .output()
        .unwrap();
    let help = String::from_utf8_lossy(&help.stdout);
    for text in [
        &dockerfile,
        &k8s,
        &file("docker/compose.yaml"),
        &gpu_dockerfile,
        &gpu_k8s,
    ] {
        let mut rest = text.as_str();
        while let Some(i) = rest.find("FISHEYEDET_") {
            let tail = &rest[i..];
            let end = tail
                .find(|c: char| !(c.is_ascii_uppercase() || c == '_'))
                .unwrap_or(tail.len());
            let var = &tail[..end];
            assert!(
                help.contains(var),
                "{var} is set in a deployment file but `serve` has no such variable"
            );
            rest = &tail[end..];
        }
    }
}

/// The training job passes train.py only options it has, and the training image holds what
/// the job runs (train.py needs `fisheyedet eval fits` for its targets).
#[test]
fn the_training_job_and_image_match_the_trainer() {
    let train = file("models/training/train.py");
    let options: BTreeSet<&str> = train
        .split("add_argument(\"")
        .skip(1)
        .filter_map(|s| s.split('"').next())
        .collect();
    assert!(options.contains("--device") && options.contains("--amp"));
    let job = file("docker/k8s/training/pytorchjob.yaml");
    let mut seen = 0;
    for line in job.lines().map(str::trim) {
        let Some(arg) = line.strip_prefix("- --") else {
            continue;
        };
        let name = format!("--{}", arg.split('=').next().unwrap());
        if name == "--nproc_per_node" {
            continue; // torchrun's own
        }
        assert!(
            options.contains(name.as_str()),
            "{name} is not a train.py option"
        );
        seen += 1;
    }
    assert!(seen >= 10, "{seen} train.py options in the job");
    assert!(job.contains("- train.py") && job.contains("claimName: fisheyedet-train-data"));
    assert!(file("docker/k8s/training/pvc.yaml").contains("name: fisheyedet-train-data"));
    let image = file("docker/Dockerfile.train");
    for needle in [
        "COPY models/training ./models/training",
        "/usr/local/bin/fisheyedet",
        "requirements.txt",
        "USER 10001",
        "ENTRYPOINT [\"torchrun\"]",
    ] {
        assert!(image.contains(needle), "Dockerfile.train lacks {needle}");
    }
}

/// The Indexed Job runs `process` with options it has, one shard per completion index, N the
/// same in the Job and in --shard, and the variables it sets are ones `process` reads.
#[test]
fn the_drives_job_is_an_indexed_job_of_process_shards() {
    let job = file("docker/k8s/drives/process-job.yaml");
    let help = std::process::Command::new(env!("CARGO_BIN_EXE_fisheyedet"))
        .args(["process", "--help"])
        .output()
        .unwrap();
    let help = String::from_utf8_lossy(&help.stdout).into_owned();
    let value = |key: &str| -> String {
        job.lines()
            .map(str::trim)
            .find_map(|l| l.strip_prefix(key))
            .unwrap_or_else(|| panic!("no {key} in the job"))
            .trim()
            .to_string()
    };
    assert_eq!(value("completionMode:"), "Indexed");
    let n = value("completions:");
    assert_eq!(value("parallelism:"), n);
    assert_eq!(
        value("- --shard="),
        format!("$(JOB_COMPLETION_INDEX)/{n}"),
        "--shard's N must be the Job's completions"
    );
    assert!(job.contains("batch.kubernetes.io/job-completion-index"));
    let mut seen = 0;
    let args = job.split("- process").nth(1).unwrap();
    for line in args
        .lines()
        .skip(1) // the rest of the `- process` line
        .map(str::trim)
        .take_while(|l| l.starts_with("- "))
    {
        if let Some(opt) = line.strip_prefix("- --") {
            let name = format!("--{}", opt.split('=').next().unwrap());
            assert!(help.contains(&name), "{name} is not a `process` option");
            seen += 1;
        }
    }
    assert!(seen >= 4, "{seen} options");
    assert!(help.contains("FISHEYEDET_CACHE") && job.contains("FISHEYEDET_CACHE"));
    assert!(file("scripts/check-deploy.sh").contains("docker/k8s/drives/*.yaml"));
}
