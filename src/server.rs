//! `lifemap serve`: open the store, build the router, serve until SIGINT/SIGTERM, then finish
//! in-flight requests and close the database cleanly.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

use tokio::net::TcpListener;

use crate::api::{self, ApiConfig, AppState};
use crate::engine::Engine;
use crate::store::{MapStore, SqliteStore, StoreError};
use crate::tasks::TaskQueue;

#[derive(Debug, Clone)]
pub struct ServerConfig {
    pub db: PathBuf,
    pub listen: SocketAddr,
    pub api: ApiConfig,
}

/// A server bound to its address, ready to run.
pub struct Server {
    listener: TcpListener,
    app: axum::Router,
    store: Arc<SqliteStore>,
}

impl Server {
    /// Open and migrate the database and bind the listener (port 0 picks a free port).
    pub async fn bind(config: &ServerConfig) -> anyhow::Result<Server> {
        let store = Arc::new(SqliteStore::open(&config.db).await?);
        let interrupted = store.fail_interrupted_jobs().await?;
        if interrupted > 0 {
            tracing::warn!(
                interrupted,
                "jobs left unfinished by the previous process marked failed"
            );
        }
        let (engine, loaded) = Engine::load(store.as_ref()).await?;
        tracing::info!(?loaded, "in-memory indexes rebuilt from the store");
        let engine = Arc::new(engine);
        let shared: Arc<dyn MapStore> = store.clone();
        let state = AppState {
            store: shared.clone(),
            engine: engine.clone(),
            tasks: TaskQueue::new(shared, engine),
            config: Arc::new(config.api.clone()),
            relocalizer: Arc::new(crate::reloc::Relocalizer::new(
                crate::reloc::RelocConfig::default(),
            )?),
            metrics: Arc::default(),
            reloc_slots: Arc::new(tokio::sync::Semaphore::new(
                std::thread::available_parallelism().map_or(2, |n| n.get()),
            )),
        };
        let app = api::router(state);
        let listener = TcpListener::bind(config.listen).await?;
        Ok(Server { listener, app, store })
    }

    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.listener.local_addr()
    }

    /// Serve until `shutdown` resolves; in-flight requests finish before this returns.
    pub async fn run(
        self,
        shutdown: impl std::future::Future<Output = ()> + Send + 'static,
    ) -> Result<(), StoreError> {
        let addr = self.listener.local_addr().ok();
        tracing::info!(?addr, "lifemap listening");
        let served = axum::serve(self.listener, self.app).with_graceful_shutdown(shutdown).await;
        if let Err(e) = served {
            tracing::error!(error = %e, "server error");
        }
        self.store.checkpoint().await?;
        self.store.close().await;
        tracing::info!("lifemap stopped");
        Ok(())
    }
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
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    task: Option<tokio::task::JoinHandle<Result<(), StoreError>>>,
}

impl RunningServer {
    pub async fn start(config: &ServerConfig) -> anyhow::Result<RunningServer> {
        let server = Server::bind(config).await?;
        let addr = server.local_addr()?;
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        let task = tokio::spawn(server.run(async move {
            let _ = rx.await;
        }));
        Ok(RunningServer { addr, stop: Some(tx), task: Some(task) })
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
