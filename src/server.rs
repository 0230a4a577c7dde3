//! `lifemap serve`: bind the port and answer `503 starting` while it opens the store, loads the
//! indexes and recovers; then serve the router, accepting connections (at most
//! `max_connections`, each HTTP/1.1 with the header timeout, which also closes idle keep-alive
//! connections) until SIGINT/SIGTERM, then shut down within the grace period: stop accepting,
//! let in-flight requests and a running job finish, close what is still open, checkpoint and
//! close the database.

use std::net::SocketAddr;
use std::sync::{Arc, OnceLock};

use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::service::TowerToHyperService;
use tokio::net::TcpListener;
use tokio::sync::{Semaphore, watch};
use tokio::task::JoinSet;
use tokio::time::Instant;

use crate::api::{self, ApiConfig, AppState, Limits};
use crate::indexes::Indexes;
use crate::service::RelocAdmission;
use crate::shutdown::InFlight;
use crate::store::health::StorageHealth;
use crate::store::{Backend, Database, MapStore, StoreError};
use crate::tasks::follow::Follower;
use crate::tasks::{TaskQueue, recovery};

#[derive(Debug, Clone)]
pub struct ServerConfig {
    /// A SQLite file or a PostgreSQL URL (`--db`).
    pub db: Database,
    pub listen: SocketAddr,
    pub api: ApiConfig,
    /// Cap on the database file's size (writes beyond answer 507 `storage_full`).
    pub db_max_bytes: Option<u64>,
}

/// A server bound to its address and accepting, its store loaded and recovered, ready to run.
pub struct Server {
    addr: SocketAddr,
    /// The accept loop, started before the store is loaded (see [`Server::bind`]); it returns
    /// its connections once `stop_accepting` is set.
    accepting: tokio::task::JoinHandle<Connections>,
    stop_accepting: watch::Sender<bool>,
    limits: Limits,
    max_connections: usize,
    loaded: Loaded,
}

/// What [`Server::bind`] opened and started behind the accept loop.
struct Loaded {
    store: Backend,
    tasks: TaskQueue,
    inflight: Arc<InFlight>,
    reloc: Arc<RelocAdmission>,
    storage_watch: tokio::task::JoinHandle<()>,
    /// Catching up with other nodes' writes and taking over the jobs of nodes that died (a
    /// shared PostgreSQL store only).
    follower: Option<(tokio::task::JoinHandle<()>, tokio::task::JoinHandle<()>)>,
}

/// File descriptors kept for the database, its WAL and the process itself, below the limit
/// that caps connections.
const RESERVED_FDS: u64 = 64;

impl Server {
    /// Open and migrate the database, recover what a previous process left unfinished (see
    /// `tasks::recovery`) and bind the listener (port 0 picks a free port).
    pub async fn bind(config: &ServerConfig) -> anyhow::Result<Server> {
        if !config.api.auth.enabled && !config.listen.ip().is_loopback() {
            anyhow::bail!(
                "refusing to start without access control on {}: --insecure-no-auth is for a \
                 loopback address only (127.0.0.1 or ::1); drop it and use tokens \
                 (LIFEMAP_ADMIN_TOKEN or `lifemap token create`)",
                config.listen
            );
        }
        let fd_limit = raise_fd_limit();
        let limits = config.api.limits.clone();
        let max_connections = connection_cap(limits.max_connections, fd_limit);
        // The port first, so probes meet `starting` (503) while the store loads, never a refusal.
        let listener = TcpListener::bind(config.listen).await?;
        let addr = listener.local_addr()?;
        let gate = Arc::new(OnceLock::new());
        let (stop_accepting, mut stop) = watch::channel(false);
        let mut connections = Connections::new(max_connections, &limits);
        let app = starting_gate(gate.clone());
        let accepting = tokio::spawn(async move {
            let stopped = async move {
                let _ = stop.wait_for(|s| *s).await;
            };
            connections.accept_until(listener, app, stopped).await;
            connections
        });
        tracing::info!(%addr, max_connections, "lifemap listening; loading the store");
        let (loaded, app) = match Self::load(config, &limits).await {
            Ok(loaded) => loaded,
            Err(e) => {
                stop_accepting.send_replace(true);
                if let Ok(connections) = accepting.await {
                    connections.drain(Instant::now()).await;
                }
                return Err(e);
            }
        };
        let _ = gate.set(app);
        Ok(Server { addr, accepting, stop_accepting, limits, max_connections, loaded })
    }

    /// Open, migrate and load the store, recover, and build the router.
    async fn load(
        config: &ServerConfig,
        limits: &Limits,
    ) -> anyhow::Result<(Loaded, axum::Router)> {
        let store = Backend::open(&config.db, config.db_max_bytes).await?;
        let shared: Arc<dyn MapStore> = store.map_store();
        // Read before loading, so what other nodes write meanwhile is caught up after.
        let feed = match store.change_feed() {
            Some(feed) => Some((feed.map_versions().await?, feed)),
            None => None,
        };
        let (indexes, loaded) = Indexes::load(shared.as_ref()).await?;
        tracing::info!(?loaded, "in-memory indexes rebuilt from the store");
        let indexes = Arc::new(indexes);
        let health = Arc::new(StorageHealth::default());
        let tasks = TaskQueue::new(shared.clone(), indexes.clone(), health.clone())
            .with_generic_vocabulary(config.api.generic_vocabulary);
        let recovered = recovery::recover_at_start(&tasks).await?;
        if recovered != recovery::StartRecovery::default() {
            tracing::warn!(?recovered, "recovered what the previous process left unfinished");
        }
        let storage_watch = tokio::spawn(recovery::watch_storage(tasks.clone()));
        let follower = feed.map(|(versions, feed)| {
            let follower = Follower::new(feed, shared.clone(), indexes.clone(), versions);
            let orphans = tokio::spawn(recovery::watch_orphaned_jobs(tasks.clone()));
            (tokio::spawn(follower.run()), orphans)
        });
        let inflight = Arc::new(InFlight::default());
        let reloc = Arc::new(RelocAdmission::per_core(
            limits.reloc_slots,
            limits.reloc_queue,
            limits.reloc_queue_wait,
        ));
        let access = store.access();
        let auth =
            Arc::new(crate::auth::Authenticator::new(config.api.auth.clone(), access.clone()));
        if !config.api.auth.enabled {
            tracing::warn!("access control is OFF (--insecure-no-auth): every request is an admin");
        }
        let app = crate::service::App {
            store: shared.clone(),
            indexes: indexes.clone(),
            tasks: tasks.clone(),
            relocalizer: Arc::new(crate::reloc::Relocalizer::new(
                crate::reloc::RelocConfig::default(),
            )?),
            admission: reloc.clone(),
            verify_all_max_keyframes: config.api.verify_all_max_keyframes,
        };
        let state = AppState {
            app,
            access,
            dashboard: store.dashboard(),
            auth,
            health,
            config: Arc::new(config.api.clone()),
            metrics: Arc::default(),
            inflight: inflight.clone(),
        };
        let app = api::router(state);
        Ok((Loaded { store, tasks, inflight, reloc, storage_watch, follower }, app))
    }

    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        Ok(self.addr)
    }

    /// The relocalization queue (tests hold its slots to make overload deterministic).
    pub fn reloc_admission(&self) -> Arc<RelocAdmission> {
        self.loaded.reloc.clone()
    }

    /// Serve until `shutdown` resolves, then stop within the grace period (see the module doc).
    pub async fn run(
        self,
        shutdown: impl std::future::Future<Output = ()> + Send + 'static,
    ) -> Result<(), StoreError> {
        tracing::info!(addr = %self.addr, max_connections = self.max_connections, "lifemap ready");
        shutdown.await;
        self.stop_accepting.send_replace(true);
        let connections = self
            .accepting
            .await
            .map_err(|e| StoreError::Backend(format!("the accept loop failed: {e}")))?;
        let deadline = Instant::now() + self.limits.shutdown_grace;
        // Connections drain, handler tasks and the running job finish, all by the deadline.
        let loaded = self.loaded;
        tokio::join!(connections.drain(deadline), loaded.tasks.shutdown(deadline), async {
            if tokio::time::timeout_at(deadline, loaded.inflight.wait_idle()).await.is_err() {
                tracing::warn!(
                    running = loaded.inflight.running(),
                    "requests still running at the end of the grace period"
                );
            }
        });
        loaded.storage_watch.abort();
        if let Some((follower, orphans)) = &loaded.follower {
            follower.abort();
            orphans.abort();
        }
        let closing = loaded.store.close();
        // A write the grace period let go of may still hold a connection: bounded too.
        match tokio::time::timeout(self.limits.shutdown_grace, closing).await {
            Ok(closed) => closed?,
            Err(_) => tracing::warn!("the database did not close within the grace period"),
        }
        tracing::info!("lifemap stopped");
        Ok(())
    }
}

/// The router served from the moment the port is bound: while `gate` is empty (the store is
/// loading) `/healthz` answers `ok`, `/readyz` 503 `starting …`, and every other route 503
/// `starting` with `Retry-After`; then every request goes to the router in `gate`.
fn starting_gate(gate: Arc<OnceLock<axum::Router>>) -> axum::Router {
    use axum::response::IntoResponse;
    use tower::ServiceExt;
    axum::Router::new().fallback(move |req: axum::extract::Request| {
        let gate = gate.clone();
        async move {
            if let Some(app) = gate.get() {
                return match app.clone().oneshot(req).await {
                    Ok(response) => response,
                    Err(never) => match never {},
                };
            }
            let unavailable = axum::http::StatusCode::SERVICE_UNAVAILABLE;
            let retry = [(axum::http::header::RETRY_AFTER, "1")];
            match req.uri().path() {
                "/healthz" => "ok".into_response(),
                "/readyz" => (unavailable, retry, "starting: loading the map store and indexes")
                    .into_response(),
                _ => {
                    let body = serde_json::json!({"error": {
                        "code": "starting",
                        "message": "the server is loading the map store and indexes; retry shortly",
                    }});
                    (unavailable, retry, axum::Json(body)).into_response()
                }
            }
        }
    })
}

/// The accept loop and its connections.
struct Connections {
    /// One permit per open connection.
    slots: Arc<Semaphore>,
    http: hyper::server::conn::http1::Builder,
    open: JoinSet<()>,
    /// Set once shutdown starts: each connection closes after its current response.
    stop: watch::Sender<bool>,
}

impl Connections {
    fn new(max_connections: usize, limits: &Limits) -> Connections {
        let mut http = hyper::server::conn::http1::Builder::new();
        http.timer(TokioTimer::new()).header_read_timeout(limits.header_timeout);
        Connections {
            slots: Arc::new(Semaphore::new(max_connections.max(1))),
            http,
            open: JoinSet::new(),
            stop: watch::Sender::new(false),
        }
    }

    /// Accept until `shutdown` resolves; then the listener is closed.
    async fn accept_until(
        &mut self,
        listener: TcpListener,
        app: axum::Router,
        shutdown: impl std::future::Future<Output = ()>,
    ) {
        tokio::pin!(shutdown);
        loop {
            // A free slot first: at the cap, new connections wait in the kernel's backlog.
            let permit = tokio::select! {
                _ = &mut shutdown => break,
                permit = self.slots.clone().acquire_owned() => permit,
            };
            let Ok(permit) = permit else { break };
            let stream = tokio::select! {
                _ = &mut shutdown => break,
                accepted = listener.accept() => match accepted {
                    Ok((stream, _)) => stream,
                    Err(e) => {
                        // EMFILE and the like: back off instead of spinning.
                        tracing::warn!(error = %e, "accept error");
                        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
                        continue;
                    }
                },
            };
            while self.open.try_join_next().is_some() {}
            let _ = stream.set_nodelay(true);
            let service = TowerToHyperService::new(app.clone());
            let conn = self.http.serve_connection(TokioIo::new(stream), service);
            let mut stopped = self.stop.subscribe();
            self.open.spawn(async move {
                let _permit = permit;
                tokio::pin!(conn);
                let ended = tokio::select! {
                    ended = conn.as_mut() => ended,
                    _ = async { stopped.wait_for(|s| *s).await.map(|_| ()) } => {
                        conn.as_mut().graceful_shutdown();
                        conn.await
                    }
                };
                if let Err(e) = ended {
                    tracing::debug!(error = %e, "connection ended with an error");
                }
            });
        }
        tracing::info!(open = self.open.len(), "shutting down: no longer accepting");
    }

    /// Ask every connection to close after its current response (idle ones close at once);
    /// abort those still open at `deadline` (half-sent requests).
    async fn drain(mut self, deadline: Instant) {
        self.stop.send_replace(true);
        let drained = tokio::time::timeout_at(deadline, async {
            while self.open.join_next().await.is_some() {}
        });
        if drained.await.is_err() {
            tracing::warn!(
                open = self.open.len(),
                "closing connections still open after the grace period"
            );
            self.open.shutdown().await;
        }
    }
}

/// The connection cap: the configured one, kept `RESERVED_FDS` below the file-descriptor limit.
fn connection_cap(configured: usize, fd_limit: Option<u64>) -> usize {
    let Some(limit) = fd_limit else { return configured };
    let room = limit.saturating_sub(RESERVED_FDS).max(1);
    if configured as u64 > room {
        tracing::warn!(
            configured,
            fd_limit = limit,
            cap = room,
            "max_connections lowered to stay below the open-file limit"
        );
        room as usize
    } else {
        configured
    }
}

/// Raise the soft open-file limit to the hard one (Linux defaults the soft limit to 1024 while
/// the hard one is far higher); returns the soft limit in force, if known.
fn raise_fd_limit() -> Option<u64> {
    #[cfg(unix)]
    {
        let mut lim = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
        // SAFETY: getrlimit / setrlimit read and write the one `rlimit` struct passed.
        if unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut lim) } != 0 {
            return None;
        }
        // An unlimited hard limit is refused above the kernel's nr_open (2^20 by default).
        let target = lim.rlim_max.min(1 << 20);
        if lim.rlim_cur < target {
            let raised = libc::rlimit { rlim_cur: target, rlim_max: lim.rlim_max };
            // SAFETY: as above.
            if unsafe { libc::setrlimit(libc::RLIMIT_NOFILE, &raised) } == 0 {
                tracing::info!(from = lim.rlim_cur, to = target, "open-file limit raised");
                lim = raised;
            }
        }
        Some(lim.rlim_cur)
    }
    #[cfg(not(unix))]
    None
}

/// Resolves on SIGINT (Ctrl-C) or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(e) => {
                tracing::warn!(error = %e, "cannot listen for SIGTERM");
                std::future::pending::<()>().await
            }
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = term => {},
    }
    tracing::info!("shutdown signal received; finishing in-flight requests");
}

/// Start a server on a background task; returns its address and a handle that stops it.
pub struct RunningServer {
    pub addr: SocketAddr,
    /// The server's relocalization queue.
    pub reloc: Arc<RelocAdmission>,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    task: Option<tokio::task::JoinHandle<Result<(), StoreError>>>,
}

impl RunningServer {
    pub async fn start(config: &ServerConfig) -> anyhow::Result<RunningServer> {
        let server = Server::bind(config).await?;
        let addr = server.local_addr()?;
        let reloc = server.reloc_admission();
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        let task = tokio::spawn(server.run(async move {
            let _ = rx.await;
        }));
        Ok(RunningServer { addr, reloc, stop: Some(tx), task: Some(task) })
    }

    pub fn url(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// Stop gracefully and wait until the database is closed.
    pub async fn stop(mut self) -> anyhow::Result<()> {
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(());
        }
        if let Some(task) = self.task.take() {
            task.await??;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::body::Body;
    use axum::http::{Request, StatusCode};
    use tower::ServiceExt;

    async fn get(app: &axum::Router, path: &str) -> (StatusCode, Option<String>, String) {
        let req = Request::get(path).body(Body::empty()).expect("request");
        let res = app.clone().oneshot(req).await.expect("infallible");
        let retry = res.headers().get("retry-after").map(|v| v.to_str().unwrap_or("").to_owned());
        let status = res.status();
        let bytes = axum::body::to_bytes(res.into_body(), 1 << 16).await.expect("body");
        (status, retry, String::from_utf8_lossy(&bytes).into_owned())
    }

    #[tokio::test]
    async fn while_loading_probes_see_starting_and_then_the_real_router() {
        let gate = Arc::new(OnceLock::new());
        let app = starting_gate(gate.clone());
        assert_eq!(get(&app, "/healthz").await, (StatusCode::OK, None, "ok".into()));
        let (status, retry, body) = get(&app, "/readyz").await;
        assert_eq!((status, retry.as_deref()), (StatusCode::SERVICE_UNAVAILABLE, Some("1")));
        assert!(body.starts_with("starting"), "{body}");
        let (status, retry, body) = get(&app, "/v1/maps").await;
        assert_eq!((status, retry.as_deref()), (StatusCode::SERVICE_UNAVAILABLE, Some("1")));
        let body: serde_json::Value = serde_json::from_str(&body).expect("JSON error");
        assert_eq!(body["error"]["code"], "starting");

        let real = axum::Router::new().route("/readyz", axum::routing::get(|| async { "ready" }));
        assert!(gate.set(real).is_ok());
        assert_eq!(get(&app, "/readyz").await, (StatusCode::OK, None, "ready".into()));
        assert_eq!(get(&app, "/v1/maps").await.0, StatusCode::NOT_FOUND, "the real router's 404");
    }
}
