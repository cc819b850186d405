//! Hot reload (Triton's model control, the fleet way): the models folder is read again and
//! each graph that was added, changed or removed since is acted on, while the others serve on.
//!
//! - A changed graph (other bytes: another sha256) is loaded and warmed as a new version
//!   beside the serving one, then swapped in at once. Requests admitted before the swap finish
//!   on the old version (they hold its batcher); new ones go to the new one. Readiness never
//!   drops: nothing is swapped until its successor is warm.
//! - A graph that fails to load or warm leaves the old version serving; the failure shows in
//!   the model's `rejected` field and in `fisheyedet_model_reloads_total{result="failed"}`.
//!   The same bytes are not tried again until the file changes.
//! - A new graph is registered (loading) and served once warm; a removed one leaves the list at
//!   once, its admitted work drains, then its sessions are dropped.
//!
//! Triggers: SIGHUP, `POST /admin/reload` on the admin port, and `--watch-models` (a poll of
//! the folder: size and modification time first, the hash only when they moved). Polling,
//! not inotify, because Kubernetes updates ConfigMap and volume mounts by swapping symlinks,
//! which file watchers miss or see as a storm of events.

use std::sync::Arc;

use serde::Serialize;

use crate::server::registry::{
    FileStamp, GraphFile, ModelEntry, ModelState, ModelVersion, discover, read, write,
};
use crate::server::service::Service;

/// What a reload did to one model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Action {
    /// A new graph, now serving (or failed: see `reason`).
    Added,
    /// A changed graph, now serving in place of `previous`.
    Updated,
    Unchanged,
    /// Its graph is gone: it drains and unloads.
    Removed,
    /// The changed graph failed to load; `previous` (the version before) still serves.
    Failed,
    /// Its first load is still running; left alone.
    Loading,
}

#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct Outcome {
    pub model: String,
    pub action: Action,
    /// The version serving after the reload (or the one that failed).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub version: Option<String>,
    /// The version before, where there was one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub previous: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
}

#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct Report {
    pub models: Vec<Outcome>,
}

impl Report {
    /// Whether anything was added, updated, removed or failed.
    pub fn changed(&self) -> bool {
        self.models
            .iter()
            .any(|o| !matches!(o.action, Action::Unchanged | Action::Loading))
    }
}

impl Outcome {
    fn new(model: &str, action: Action) -> Outcome {
        Outcome {
            model: model.to_string(),
            action,
            version: None,
            previous: None,
            reason: None,
        }
    }
}

impl Service {
    /// Reads the models folder again and loads, swaps and removes what changed (see the
    /// module's notes). One reload runs at a time; a second waits for the first. A folder
    /// that cannot be read or holds no graphs changes nothing (a volume being remounted must
    /// not unload every model).
    pub async fn reload(self: &Arc<Self>) -> Result<Report, String> {
        let _one = self.reloading.lock().await;
        if self.is_shutting_down() {
            return Err("the server is shutting down".into());
        }
        let dir = self.config.models.clone();
        let found = tokio::task::spawn_blocking(move || discover(&dir))
            .await
            .map_err(|e| e.to_string())?
            .map_err(|e| format!("{e}; nothing was reloaded"))?;
        let mut out = Vec::new();
        for (name, path) in &found {
            let existing = read(&self.models).get(name).cloned();
            let outcome = match existing {
                Some(entry) => self.reload_one(&entry, path).await,
                None => self.add(name.clone(), path).await,
            };
            out.push(outcome);
        }
        let gone: Vec<Arc<ModelEntry>> = read(&self.models)
            .values()
            .filter(|m| !found.iter().any(|(n, _)| *n == m.name))
            .cloned()
            .collect();
        for entry in gone {
            write(&self.models).remove(&entry.name);
            let v = entry.current();
            v.close();
            self.metrics.unserved(&entry.name, &v.id);
            self.count(&entry.name, "removed");
            tracing::info!(model = %entry.name, version = %v.id, "model removed: draining");
            let mut o = Outcome::new(&entry.name, Action::Removed);
            o.previous = Some(v.id.clone());
            out.push(o);
        }
        out.sort_by(|a, b| a.model.cmp(&b.model));
        Ok(Report { models: out })
    }

    fn count(&self, model: &str, result: &str) {
        self.metrics
            .model_reloads
            .with_label_values(&[model, result])
            .inc();
    }

    /// Loads `file` as a new version of `entry` on a blocking thread.
    async fn load_new(
        self: &Arc<Self>,
        entry: &Arc<ModelEntry>,
        file: GraphFile,
    ) -> Arc<ModelVersion> {
        let version = Arc::new(ModelVersion::new(&file));
        let (svc, v) = (self.clone(), version.clone());
        let rt = tokio::runtime::Handle::current();
        let name = entry.name.clone();
        let loaded = tokio::task::spawn_blocking(move || {
            v.load(&name, &file.bytes, &svc.config, &svc.metrics, &rt);
        })
        .await;
        if loaded.is_err() {
            version.close();
        }
        version
    }

    async fn add(self: &Arc<Self>, name: String, path: &std::path::Path) -> Outcome {
        let (entry, file) = self.register(name.clone(), path, false);
        let mut o = Outcome::new(&name, Action::Added);
        if let Some(file) = file {
            let (svc, e, rt) = (
                self.clone(),
                entry.clone(),
                tokio::runtime::Handle::current(),
            );
            let _ = tokio::task::spawn_blocking(move || {
                let v = e.current();
                svc.load_version(&e, &v, &file, &rt);
            })
            .await;
        }
        let v = entry.current();
        o.version = Some(v.id.clone());
        match v.state() {
            ModelState::Failed(why) => {
                o.reason = Some(why);
                self.count(&name, "failed");
            }
            _ => self.count(&name, "added"),
        }
        tracing::info!(model = %name, version = %v.id, "model added");
        o
    }

    async fn reload_one(
        self: &Arc<Self>,
        entry: &Arc<ModelEntry>,
        path: &std::path::Path,
    ) -> Outcome {
        let current = entry.current();
        let mut o = Outcome::new(&entry.name, Action::Unchanged);
        o.version = Some(current.id.clone());
        if current.state() == ModelState::Loading {
            o.action = Action::Loading;
            return o;
        }
        let stamp = FileStamp::of(path).ok();
        let refused = entry.rejected();
        if stamp == Some(current.stamp())
            || (stamp.is_some() && refused.as_ref().map(|r| r.file) == stamp)
        {
            return o;
        }
        let p = path.to_path_buf();
        let file = match tokio::task::spawn_blocking(move || GraphFile::read(&p)).await {
            Ok(Ok(f)) => f,
            // Gone or unreadable between the listing and the read: the next reload sees it.
            _ => return o,
        };
        if file.version == current.id {
            current.restamp(file.stamp);
            return o;
        }
        if refused.as_ref().is_some_and(|r| r.version == file.version) {
            return o;
        }
        let next = self.load_new(entry, file).await;
        o.version = Some(next.id.clone());
        o.previous = Some(current.id.clone());
        if next.is_ready() {
            let old = entry.swap(next.clone());
            old.close();
            self.metrics.serving(&entry.name, &next.id, Some(&old.id));
            self.count(&entry.name, "updated");
            tracing::info!(model = %entry.name, version = %next.id, previous = %old.id, "model updated");
            o.action = Action::Updated;
            return o;
        }
        let why = match next.state() {
            ModelState::Failed(why) => why,
            other => format!("{other:?}"),
        };
        self.count(&entry.name, "failed");
        o.action = Action::Failed;
        o.reason = Some(why);
        if current.is_ready() {
            tracing::warn!(model = %entry.name, version = %next.id, serving = %current.id, "replacement failed; the old version serves on");
            entry.reject(&next);
        } else {
            // Nothing was serving: the newer failure is the state.
            entry.swap(next);
        }
        o
    }
}

/// Reloads every `interval` until shutdown (`--watch-models`).
pub async fn watch(svc: Arc<Service>, interval: std::time::Duration) {
    let stopped = svc.stopped();
    tokio::pin!(stopped);
    loop {
        tokio::select! {
            _ = tokio::time::sleep(interval) => {}
            _ = &mut stopped => return,
        }
        match svc.reload().await {
            Ok(r) if r.changed() => tracing::info!(report = ?r.models, "models folder changed"),
            Ok(_) => {}
            Err(e) => tracing::warn!(error = %e, "watching the models folder"),
        }
    }
}
