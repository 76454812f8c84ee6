//! `panodepth serve`: the gRPC depth service (the library's `panodepth::server`).

use anyhow::Context;

pub use panodepth::server::ServeArgs;

pub fn run(args: ServeArgs) -> anyhow::Result<()> {
    init_tracing(args.log_json);
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().thread_name("grpc").build().context("starting tokio")?;
    runtime.block_on(async move {
        let shutdown = panodepth::server::shutdown::signal().context("installing signal handlers")?;
        let listener = tokio::net::TcpListener::bind(args.listen).await.with_context(|| format!("binding {}", args.listen))?;
        panodepth::server::run(listener, args, shutdown).await
    })
}

/// Logs to stderr, human-readable or JSON lines; `RUST_LOG` filters (default `info`).
fn init_tracing(json: bool) {
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let builder = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).with_ansi(ansi);
    // A second subscriber (tests calling twice) is harmless: keep the first.
    let _ = if json { builder.json().with_current_span(true).try_init() } else { builder.try_init() };
}
