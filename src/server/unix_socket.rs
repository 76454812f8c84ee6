//! The service on a Unix domain socket (`serve --listen-unix PATH`, clients `--server unix:PATH`):
//! for a robot whose client runs on the server's machine, the same gRPC without the TCP/IP stack
//! between them (a 0.8 MB + 0.5 MB round trip measured 0.51 ms over loopback TCP and 0.11 ms
//! over a Unix socket). The socket file's permissions are its access control; TLS is not offered
//! on it.

use std::os::unix::fs::FileTypeExt;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use tokio::net::{UnixListener, UnixStream};
use tonic::transport::{Channel, Endpoint, Uri};

/// The URL scheme of a Unix-socket server: `unix:/run/panodepth.sock`.
pub const SCHEME: &str = "unix:";

/// The socket file of a bound listener: removed when this is dropped, so that whichever way the
/// server ends (drained, drain timeout, model failing to load) the next start finds no stale file.
#[derive(Debug)]
pub struct SocketFile(PathBuf);

impl Drop for SocketFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// Binds `path`. A socket file that no server answers on (left by one that died) is replaced; a
/// live one, or a file that is not a socket, is an error that names the path.
///
/// # Errors
/// As above, and the path cannot be bound (missing folder, permissions).
pub fn bind(path: &Path) -> anyhow::Result<(UnixListener, SocketFile)> {
    if let Ok(meta) = std::fs::symlink_metadata(path) {
        if !meta.file_type().is_socket() {
            bail!("--listen-unix {} exists and is not a socket: refusing to replace it", path.display());
        }
        if std::os::unix::net::UnixStream::connect(path).is_ok() {
            bail!("--listen-unix {}: a running server answers there; stop it or pick another path", path.display());
        }
        std::fs::remove_file(path).with_context(|| format!("removing the stale socket {}", path.display()))?;
    }
    let listener = UnixListener::bind(path).with_context(|| format!("binding the Unix socket {}", path.display()))?;
    Ok((listener, SocketFile(path.to_owned())))
}

/// The socket path of a `unix:PATH` server URL, `None` for any other URL.
pub fn path_of(url: &str) -> Option<&Path> {
    url.strip_prefix(SCHEME).map(Path::new)
}

/// An HTTP/2 channel over the socket at `path`, with `endpoint`'s settings.
///
/// # Errors
/// No server listens at `path`.
pub async fn channel(endpoint: Endpoint, path: &Path) -> anyhow::Result<Channel> {
    let path = path.to_owned();
    let shown = path.display().to_string();
    // The endpoint's URI only names the HTTP/2 authority; the connector ignores it.
    endpoint
        .connect_with_connector(tower::service_fn(move |_: Uri| {
            let path = path.clone();
            async move { Ok::<_, std::io::Error>(hyper_util::rt::TokioIo::new(UnixStream::connect(path).await?)) }
        }))
        .await
        .with_context(|| format!("connecting to the Unix socket {shown} (is `panodepth serve --listen-unix {shown}` running?)"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls() {
        assert_eq!(path_of("unix:/run/p.sock"), Some(Path::new("/run/p.sock")));
        assert_eq!(path_of("unix:rel.sock"), Some(Path::new("rel.sock")));
        assert_eq!(path_of("http://127.0.0.1:50051"), None);
    }

    #[tokio::test]
    async fn stale_sockets_are_replaced_live_ones_and_other_files_are_not() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.sock");
        let (live, _first) = bind(&path).unwrap();
        let err = bind(&path).unwrap_err().to_string();
        assert!(err.contains("a running server answers there"), "{err}");
        drop(live);
        // The file is still there (its guard too), but nobody listens: replaced.
        assert!(path.exists());
        let (_again, file) = bind(&path).unwrap();
        drop(file);
        assert!(!path.exists(), "the guard removes the socket file");
        let plain = dir.path().join("not-a-socket");
        std::fs::write(&plain, b"keep me").unwrap();
        let err = bind(&plain).unwrap_err().to_string();
        assert!(err.contains("is not a socket"), "{err}");
        assert_eq!(std::fs::read(&plain).unwrap(), b"keep me");
    }
}
