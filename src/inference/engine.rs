//! A pool of ONNX Runtime sessions for one model on one execution provider.
//!
//! `ort`'s `Session::run` takes `&mut self` (ONNX Runtime's allocators are not thread safe), so
//! concurrency comes from several sessions, each used by one caller at a time. Callers block in
//! [`Engine::infer`]; the service calls it from blocking threads, never from the async executor.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Condvar, Mutex};

use image::RgbImage;
use ort::session::Session;
use ort::value::TensorRef;
use panocore::raster::Plane;

use super::contract::ModelContract;
use super::{Error, preprocess, runtime};

/// Which execution provider the caller asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Device {
    /// CUDA when it can be registered (GPU, driver and the CUDA build of ONNX Runtime present), else CPU.
    Auto,
    Cpu,
    Cuda,
}

crate::choice::choice!(Device {
    Auto => "auto": "CUDA when it can be registered (GPU, driver and the CUDA build of ONNX Runtime present), else CPU",
    Cpu => "cpu": "ONNX Runtime's CPU provider",
    Cuda => "cuda": "CUDA; an error when it cannot be registered",
});

/// The execution provider that actually runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExecutionProvider {
    Cpu,
    Cuda,
}

impl ExecutionProvider {
    pub fn name(self) -> &'static str {
        match self {
            ExecutionProvider::Cpu => "cpu",
            ExecutionProvider::Cuda => "cuda",
        }
    }
}

#[derive(Clone, Debug)]
pub struct EngineConfig {
    pub device: Device,
    /// Sessions in the pool: how many inferences may run at once.
    pub sessions: usize,
    /// ONNX Runtime intra-op threads per session (so ORT and the SGM pool share the cores).
    pub intra_threads: usize,
}

impl Default for EngineConfig {
    fn default() -> Self {
        Self { device: Device::Auto, sessions: 1, intra_threads: 1 }
    }
}

pub struct Engine {
    contract: ModelContract,
    provider: ExecutionProvider,
    path: PathBuf,
    sessions: usize,
    pool: Mutex<Vec<Session>>,
    returned: Condvar,
}

fn ort_err<R>(context: &'static str) -> impl FnOnce(ort::Error<R>) -> Error {
    move |e| Error::Ort(format!("{context}: {e}"))
}

impl Engine {
    /// Loads the model, checks its contract, and builds `config.sessions` sessions.
    ///
    /// # Errors
    /// A missing/corrupt model file, a model without the panodepth contract or whose declared
    /// input/output names are not in the graph, no ONNX Runtime library, or `--device cuda` when
    /// CUDA cannot be registered.
    pub fn load(path: &Path, config: &EngineConfig) -> Result<Self, Error> {
        if config.sessions == 0 || config.intra_threads == 0 {
            return Err(Error::Config("sessions and intra-op threads must be at least 1"));
        }
        let bytes = std::fs::read(path).map_err(|source| Error::ReadModel { path: path.to_owned(), source })?;
        let env = runtime::environment()?;
        let mut provider = None;
        let mut sessions = Vec::with_capacity(config.sessions);
        for _ in 0..config.sessions {
            let (session, ep) = build_session(&env, &bytes, config, provider)
                .map_err(|e| Error::LoadModel { path: path.to_owned(), source: Box::new(e) })?;
            provider = Some(ep);
            sessions.push(session);
        }
        let provider = provider.expect("at least one session");
        let contract = contract_of(&sessions[0]).map_err(|e| Error::ModelContract { path: path.to_owned(), source: Box::new(e) })?;
        tracing::info!(model = %contract.model_name, version = %contract.model_version, ep = provider.name(),
            sessions = config.sessions, "model loaded");
        Ok(Self {
            contract,
            provider,
            path: path.to_owned(),
            sessions: config.sessions,
            pool: Mutex::new(sessions),
            returned: Condvar::new(),
        })
    }

    pub fn contract(&self) -> &ModelContract {
        &self.contract
    }
    pub fn provider(&self) -> ExecutionProvider {
        self.provider
    }
    pub fn path(&self) -> &Path {
        &self.path
    }
    /// Sessions in the pool (inferences that can run at once).
    pub fn sessions(&self) -> usize {
        self.sessions
    }

    /// Runs every session once on a blank frame so that the first real request does not pay for
    /// ONNX Runtime's lazy initialisation.
    pub fn warm_up(&self) -> Result<(), Error> {
        self.warm_up_batch(1)
    }

    /// As [`Engine::warm_up`] with a batch of `n` blank frames per session, so that the first
    /// full dynamic batch does not pay for ONNX Runtime sizing its buffers for it.
    pub fn warm_up_batch(&self, n: usize) -> Result<(), Error> {
        let c = &self.contract;
        let blank = RgbImage::new(c.native_width as u32, c.native_height as u32);
        let batch = vec![&blank; n.max(1)];
        for _ in 0..self.sessions {
            self.infer(&batch)?;
        }
        Ok(())
    }

    /// Inverse depth (1/m) for each image, at the model's native resolution, in one batch.
    pub fn infer(&self, images: &[&RgbImage]) -> Result<Vec<Plane<f32>>, Error> {
        let (w, h) = (self.contract.native_width, self.contract.native_height);
        let input = preprocess::input_tensor(images, w, h);
        self.infer_tensor(&input)
    }

    /// As [`Engine::infer`], for frames already prepared by [`preprocess::input_frame`] at the
    /// native size (what the batcher's callers send).
    ///
    /// # Errors
    /// A frame of the wrong length, or the network failing.
    pub fn infer_frames(&self, frames: &[Vec<f32>]) -> Result<Vec<Plane<f32>>, Error> {
        let input = preprocess::stack_frames(frames, self.contract.native_width, self.contract.native_height)?;
        self.infer_tensor(&input)
    }

    fn infer_tensor(&self, input: &ndarray::Array4<f32>) -> Result<Vec<Plane<f32>>, Error> {
        let (w, h) = (self.contract.native_width, self.contract.native_height);
        let mut session = self.checkout();
        let result = run(&mut session, &self.contract, input, input.shape()[0], w, h);
        self.checkin(session);
        result
    }

    fn checkout(&self) -> Session {
        let mut pool = self.pool.lock().expect("session pool poisoned");
        loop {
            if let Some(s) = pool.pop() {
                return s;
            }
            pool = self.returned.wait(pool).expect("session pool poisoned");
        }
    }

    fn checkin(&self, session: Session) {
        self.pool.lock().expect("session pool poisoned").push(session);
        self.returned.notify_one();
    }
}

fn run(
    session: &mut Session,
    contract: &ModelContract,
    input: &ndarray::Array4<f32>,
    n: usize,
    w: usize,
    h: usize,
) -> Result<Vec<Plane<f32>>, Error> {
    let tensor = TensorRef::from_array_view(input.view()).map_err(ort_err("building the input tensor"))?;
    let outputs = session
        .run(ort::inputs![contract.input_name.as_str() => tensor])
        .map_err(ort_err("running the network"))?;
    let value = outputs
        .get(contract.output_name.as_str())
        .ok_or_else(|| Error::Output(format!("the network produced no `{}` output", contract.output_name)))?;
    let (shape, data) = value.try_extract_tensor::<f32>().map_err(ort_err("reading the network output"))?;
    let dims: Vec<i64> = shape.iter().copied().collect();
    if dims != [n as i64, 1, h as i64, w as i64] {
        return Err(Error::Output(format!("the network output has shape {dims:?}, expected [{n}, 1, {h}, {w}]")));
    }
    Ok(data.chunks_exact(w * h).map(|c| Plane::from_vec(w, h, c.to_vec())).collect())
}

/// Builds one session. `provider` is `None` for the first session (try what `config.device` asks)
/// and the provider the first one got for the rest (all sessions of a pool agree).
fn build_session(
    env: &ort::environment::Environment,
    bytes: &[u8],
    config: &EngineConfig,
    provider: Option<ExecutionProvider>,
) -> Result<(Session, ExecutionProvider), Error> {
    let want_cuda = match provider {
        Some(p) => p == ExecutionProvider::Cuda,
        None => config.device != Device::Cpu,
    };
    let base = || -> Result<ort::session::builder::SessionBuilder, Error> {
        Session::builder(env)
            .map_err(ort_err("creating a session"))?
            .with_intra_threads(config.intra_threads)
            .map_err(ort_err("setting intra-op threads"))?
            .with_inter_threads(1)
            .map_err(ort_err("setting inter-op threads"))
    };
    if want_cuda {
        let cuda = ort::ep::CUDA::default().build().error_on_failure();
        match base()?.with_execution_providers([cuda]) {
            Ok(mut builder) => {
                let session = builder.commit_from_memory(bytes).map_err(|e| Error::Ort(e.to_string()))?;
                return Ok((session, ExecutionProvider::Cuda));
            }
            Err(e) if config.device == Device::Auto && provider.is_none() => {
                tracing::info!(reason = %e, "CUDA execution provider unavailable; using CPU");
            }
            Err(e) => return Err(Error::Cuda(e.to_string())),
        }
    }
    let session = base()?.commit_from_memory(bytes).map_err(|e| Error::Ort(e.to_string()))?;
    Ok((session, ExecutionProvider::Cpu))
}

fn contract_of(session: &Session) -> Result<ModelContract, Error> {
    let meta = session.metadata().map_err(ort_err("reading model metadata"))?;
    let keys = meta.custom_keys().map_err(ort_err("reading model metadata"))?;
    let props: HashMap<String, String> = keys.into_iter().filter_map(|k| meta.custom(&k).map(|v| (k, v))).collect();
    let contract = ModelContract::from_metadata(&props)?;
    if !session.inputs().iter().any(|i| i.name() == contract.input_name) {
        return Err(Error::Contract(format!("the graph has no input `{}` named by its metadata", contract.input_name)));
    }
    if !session.outputs().iter().any(|o| o.name() == contract.output_name) {
        return Err(Error::Contract(format!("the graph has no output `{}` named by its metadata", contract.output_name)));
    }
    Ok(contract)
}
