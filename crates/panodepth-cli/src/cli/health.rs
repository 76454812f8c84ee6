//! `panodepth health --server URL`: exits 0 when the server reports SERVING, non-zero otherwise
//! (for container health checks and scripts).

use anyhow::bail;

#[derive(clap::Args, Debug)]
pub struct HealthArgs {
    /// Server URL: http://HOST:PORT, https://HOST:PORT or unix:PATH.
    #[arg(long, env = "PANODEPTH_SERVER", default_value = "http://127.0.0.1:50051")]
    server: String,
    /// Service to ask about ("" = the whole server).
    #[arg(long, default_value = panodepth::server::SERVICE_NAME)]
    service: String,
    /// TLS options for an `https://` server.
    #[command(flatten)]
    tls: panodepth::server::client::ClientTls,
}

pub fn run(args: HealthArgs) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    let status = runtime.block_on(panodepth::server::client::health_with(&args.server, &args.service, &args.tls))?;
    println!("{}", status.as_str_name());
    if status != tonic_health::pb::health_check_response::ServingStatus::Serving {
        bail!("{} is {} (not SERVING)", args.server, status.as_str_name());
    }
    Ok(())
}
