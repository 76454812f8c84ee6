//! Shared by the `service_*` integration tests: start the real `panodepth serve` binary on a
//! loopback port, wait for it to be SERVING, build requests, scrape metrics.
#![allow(dead_code)]

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex, mpsc};
use std::time::{Duration, Instant};

use image::RgbImage;
use panodepth::pipeline::{Mode, Rig};
use panodepth::server::client;
use panodepth::server::proto;

pub mod scrape;

/// The repository root: the test model, the deployment files and ONNX Runtime live there.
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The test model: `PANODEPTH_TEST_MODEL`, else the committed tiny random-weight model.
pub fn model_path() -> PathBuf {
    let path = std::env::var_os("PANODEPTH_TEST_MODEL")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo_root().join("tests/data/tiny-padenet.onnx"));
    assert!(
        path.exists(),
        "test model {} missing: export one with `cargo run -p panodepth-train -- export --random-init --seed 0 --variant lite --out X.onnx` and set PANODEPTH_TEST_MODEL=X.onnx",
        path.display()
    );
    path
}

/// A free loopback port (bound then released: the metrics exporter takes an address, not a socket).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

pub struct Server {
    pub child: Child,
    pub url: String,
    pub metrics_addr: String,
    pub log: Arc<Mutex<Vec<String>>>,
    /// The folder of a model served from a named pipe ([`Server::start_loading_slowly`]).
    model_dir: Option<tempfile::TempDir>,
}

impl Server {
    /// Starts `panodepth serve` with `extra` flags and waits until it logs its address.
    pub fn start(extra: &[&str]) -> Server {
        Self::start_wrapped(&[], extra)
    }

    /// As [`Server::start`], run through `wrapper` (a command that execs the rest, such as
    /// `prlimit --nofile=128 --`), so that the child's pid is the server's.
    pub fn start_wrapped(wrapper: &[&str], extra: &[&str]) -> Server {
        Self::launch(wrapper, &model_path(), extra)
    }

    /// As [`Server::start`], with a model that takes `delay` to load, so that the loading phase
    /// (NOT_SERVING) can be observed: the server reads the model from a named pipe, and blocks
    /// there until the test writes the model into it, `delay` after the server reported its
    /// address.
    pub fn start_loading_slowly(delay: Duration, extra: &[&str]) -> Server {
        let dir = tempfile::tempdir().unwrap();
        let pipe = dir.path().join("model.onnx");
        let made = Command::new("mkfifo").arg(&pipe).status().expect("running mkfifo");
        assert!(made.success(), "mkfifo {}", pipe.display());
        let model = std::fs::read(model_path()).unwrap();
        let mut server = Self::launch(&[], &pipe, extra);
        server.model_dir = Some(dir);
        std::thread::spawn(move || {
            std::thread::sleep(delay);
            // Opening the pipe waits for the server to open its end; a server that is gone by
            // then leaves this thread waiting, which ends with the test process.
            let _ = std::fs::write(&pipe, model);
        });
        server
    }

    fn launch(wrapper: &[&str], model: &Path, extra: &[&str]) -> Server {
        let metrics_addr = format!("127.0.0.1:{}", free_port());
        let mut command = match wrapper {
            [] => Command::new(env!("CARGO_BIN_EXE_panodepth")),
            [program, args @ ..] => {
                let mut c = Command::new(program);
                c.args(args).arg(env!("CARGO_BIN_EXE_panodepth"));
                c
            }
        };
        let mut child = command
            .args(["serve", "--listen", "127.0.0.1:0", "--metrics-listen", &metrics_addr, "--model"])
            .arg(model)
            .args(extra)
            .env("RUST_LOG", "info")
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawning panodepth serve");
        let stderr = child.stderr.take().unwrap();
        let log = Arc::new(Mutex::new(Vec::new()));
        let (tx, rx) = mpsc::channel();
        {
            let log = log.clone();
            std::thread::spawn(move || {
                for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                    if line.contains("listening") && line.contains("addr=") && !line.contains("metrics") {
                        let addr = line.split("addr=").nth(1).unwrap().split_whitespace().next().unwrap().to_owned();
                        let _ = tx.send(addr);
                    }
                    log.lock().unwrap().push(line);
                }
            });
        }
        let addr = rx.recv_timeout(Duration::from_secs(30)).unwrap_or_else(|_| {
            panic!("server did not report its address; log:\n{}", log.lock().unwrap().join("\n"))
        });
        Server { child, url: format!("http://{addr}"), metrics_addr, log, model_dir: None }
    }

    /// Starts a server and waits for SERVING.
    pub async fn start_serving(extra: &[&str]) -> Server {
        let server = Server::start(extra);
        server.wait_serving().await;
        server
    }

    pub async fn wait_serving(&self) {
        self.wait_serving_at(&self.url, &client::ClientTls::default()).await;
    }

    /// Waits for SERVING as seen at `url` with `tls` (a TLS server does not answer plaintext).
    pub async fn wait_serving_at(&self, url: &str, tls: &client::ClientTls) {
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            if let Ok(status) = client::health_with(url, panodepth::server::SERVICE_NAME, tls).await
                && status == tonic_health::pb::health_check_response::ServingStatus::Serving
            {
                return;
            }
            assert!(Instant::now() < deadline, "server never became SERVING; log:\n{}", self.log_text());
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// `host:port` the server listens on.
    pub fn addr(&self) -> &str {
        self.url.trim_start_matches("http://")
    }

    /// The server's resident memory (VmRSS), in bytes.
    pub fn rss_bytes(&self) -> u64 {
        let status = std::fs::read_to_string(format!("/proc/{}/status", self.child.id())).expect("reading the server's /proc status");
        let kb: u64 = status.lines().find_map(|l| l.strip_prefix("VmRSS:")).and_then(|v| v.split_whitespace().next()?.parse().ok()).expect("VmRSS");
        kb * 1024
    }

    /// CPU time the server has used (user + system, all threads), in seconds.
    pub fn cpu_seconds(&self) -> f64 {
        let stat = std::fs::read_to_string(format!("/proc/{}/stat", self.child.id())).expect("reading the server's /proc stat");
        // Fields after the command name (which is in parentheses and may hold spaces).
        let fields: Vec<&str> = stat.rsplit_once(')').unwrap().1.split_whitespace().collect();
        let ticks: f64 = fields[11].parse::<f64>().unwrap() + fields[12].parse::<f64>().unwrap();
        ticks / 100.0
    }

    pub fn log_text(&self) -> String {
        self.log.lock().unwrap().join("\n")
    }

    pub fn sigterm(&self) {
        let status = Command::new("kill").args(["-TERM", &self.child.id().to_string()]).status().unwrap();
        assert!(status.success());
    }

    /// Waits for the process to exit (bounded) and returns its exit code.
    pub fn wait_exit(&mut self, limit: Duration) -> Option<i32> {
        let deadline = Instant::now() + limit;
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                return status.code();
            }
            if Instant::now() > deadline {
                let _ = self.child.kill();
                panic!("server did not exit within {limit:?}; log:\n{}", self.log_text());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// `GET /metrics` over plain HTTP/1.0.
    pub fn scrape(&self) -> String {
        let mut stream = TcpStream::connect(&self.metrics_addr).expect("connecting to the metrics endpoint");
        write!(stream, "GET /metrics HTTP/1.0\r\nHost: localhost\r\n\r\n").unwrap();
        let mut body = String::new();
        stream.read_to_string(&mut body).unwrap();
        assert!(body.starts_with("HTTP/1.") && body.contains(" 200 "), "metrics answered: {}", &body[..body.len().min(200)]);
        body
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A rendered pair with exact geometry (128×64 keeps the suite fast).
pub fn pair(seed: u64) -> (RgbImage, RgbImage, f64) {
    client::synthetic_pair(128, seed).expect("rendering a synthetic pair")
}

pub fn request(id: &str, pair: &(RgbImage, RgbImage, f64), mode: Mode) -> proto::EstimateRequest {
    let rig = Rig::new(pair.2, Rig::DEFAULT_MIN_DEPTH_M).unwrap();
    client::request(id, &pair.0, &pair.1, &rig, mode)
}

pub fn png_bytes(image: &RgbImage) -> Vec<u8> {
    let mut out = Vec::new();
    image.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png).unwrap();
    out
}

/// A PNG whose IHDR claims `width × height` (valid CRC) followed by no real pixel data: a
/// decompression bomb's header.
pub fn png_claiming(width: u32, height: u32) -> Vec<u8> {
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut ihdr = b"IHDR".to_vec();
    ihdr.extend_from_slice(&width.to_be_bytes());
    ihdr.extend_from_slice(&height.to_be_bytes());
    ihdr.extend_from_slice(&[8, 2, 0, 0, 0]); // 8-bit RGB, deflate, no filter, no interlace
    png.extend_from_slice(&13u32.to_be_bytes());
    png.extend_from_slice(&ihdr);
    png.extend_from_slice(&crc32(&ihdr).to_be_bytes());
    // A tiny IDAT (an empty zlib stream): decoders want one before they report the size.
    let mut idat = b"IDAT".to_vec();
    idat.extend_from_slice(&[0x78, 0x9c, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01]);
    png.extend_from_slice(&8u32.to_be_bytes());
    png.extend_from_slice(&idat);
    png.extend_from_slice(&crc32(&idat).to_be_bytes());
    png.extend_from_slice(&[0, 0, 0, 0, b'I', b'E', b'N', b'D', 0xAE, 0x42, 0x60, 0x82]);
    png
}

fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = 0xFFFF_FFFFu32;
    for &b in bytes {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 != 0 { (crc >> 1) ^ 0xEDB8_8320 } else { crc >> 1 };
        }
    }
    !crc
}
