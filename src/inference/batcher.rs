//! Dynamic batching (Triton-style) of network calls.
//!
//! Callers hand one input each to [`Batcher::submit`] and block until their own output comes
//! back. Behind it, `workers` threads (one per ONNX Runtime session) share one **bounded** queue:
//! a worker takes the first waiting job, then keeps taking jobs until it holds `max` of them or
//! `wait` has passed since the first, runs the whole batch through its runner (one network call)
//! and answers every caller through its own reply channel. While one worker computes, the next
//! one already collects the following batch.
//!
//! * **Bounded memory**: the queue holds at most `queue` jobs; a caller blocks on a full queue
//!   (the service's admission limit keeps that short).
//! * **Abandoned callers**: a job whose [`Cancel`] fired (client left, deadline passed) is
//!   answered [`BatchError::Cancelled`] without taking a seat in a batch; one that fires while its
//!   batch fills is dropped before the batch runs. A caller whose `Cancel` fires while it waits
//!   stops waiting at once.
//! * **No panics**: a runner that fails, panics or returns the wrong number of outputs answers
//!   every caller of that batch with [`BatchError::Failed`]; the worker goes on.
//!
//! Every batch run is counted in [`BatchStats`] and recorded as `panodepth_batch_size`.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::Error;
use crate::cancel::Cancel;

/// Name of the Prometheus histogram of requests per network call.
pub const BATCH_SIZE_METRIC: &str = "panodepth_batch_size";

/// How often a waiting caller looks at its [`Cancel`], and a blocked sender retries a full queue.
const POLL: Duration = Duration::from_millis(5);

/// Why [`Batcher::submit`] returned no output.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum BatchError {
    /// The caller's [`Cancel`] fired before its batch ran; nothing was computed for it.
    #[error("the caller left or its deadline passed before its batch ran")]
    Cancelled,
    /// The batch's network call failed (the message says why); every caller of the batch gets it.
    #[error("batched network call failed: {0}")]
    Failed(String),
    /// The batcher is shutting down.
    #[error("the batcher has stopped")]
    Stopped,
}

/// Batching parameters.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BatchConfig {
    /// Most inputs per runner call (≥ 1).
    pub max: usize,
    /// Longest time a batch waits to fill, counted from its first input.
    pub wait: Duration,
    /// Worker threads (batches computed at once; one per session).
    pub workers: usize,
    /// Queue capacity (jobs waiting for a worker); 0 = `4 · max · workers`.
    pub queue: usize,
}

impl BatchConfig {
    pub fn new(max: usize, wait: Duration, workers: usize) -> Self {
        Self { max, wait, workers, queue: 0 }
    }
}

/// Counts kept by the workers (all since start).
#[derive(Debug, Default)]
pub struct BatchStats {
    batches: AtomicU64,
    inputs: AtomicU64,
    cancelled: AtomicU64,
    largest: AtomicUsize,
}

/// A copy of [`BatchStats`] at one moment.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BatchStatsSnapshot {
    /// Runner calls.
    pub batches: u64,
    /// Inputs computed (summed over batches).
    pub inputs: u64,
    /// Jobs dropped because their caller had left.
    pub cancelled: u64,
    /// The largest batch run so far.
    pub largest: usize,
}

impl BatchStats {
    pub fn snapshot(&self) -> BatchStatsSnapshot {
        BatchStatsSnapshot {
            batches: self.batches.load(Ordering::Relaxed),
            inputs: self.inputs.load(Ordering::Relaxed),
            cancelled: self.cancelled.load(Ordering::Relaxed),
            largest: self.largest.load(Ordering::Relaxed),
        }
    }
}

/// The runner as the workers call it: its error already turned into the message callers get.
type Runner<I, O> = dyn Fn(Vec<I>) -> Result<Vec<O>, String> + Send + Sync;

struct Job<I, O> {
    input: I,
    cancel: Cancel,
    reply: SyncSender<Result<O, BatchError>>,
}

/// See the module documentation.
pub struct Batcher<I, O> {
    queue: Option<SyncSender<Job<I, O>>>,
    workers: Vec<JoinHandle<()>>,
    stats: Arc<BatchStats>,
    config: BatchConfig,
}

impl<I: Send + 'static, O: Send + 'static> Batcher<I, O> {
    /// Starts `config.workers` threads that call `run` with batches of 1 to `config.max` inputs;
    /// `run` must return one output per input, in order. Its error's message (with its causes
    /// where the error's alternate form shows them) is what every caller of the batch gets.
    ///
    /// # Errors
    /// A zero `max` or `workers`, or a thread that cannot be spawned.
    pub fn start<E: std::fmt::Display>(
        config: BatchConfig,
        run: impl Fn(Vec<I>) -> Result<Vec<O>, E> + Send + Sync + 'static,
    ) -> Result<Self, Error> {
        if config.max == 0 || config.workers == 0 {
            return Err(Error::Config("batch size and batch workers must be at least 1"));
        }
        let capacity = if config.queue == 0 { 4 * config.max * config.workers } else { config.queue };
        let (tx, rx) = sync_channel::<Job<I, O>>(capacity);
        let rx = Arc::new(Mutex::new(rx));
        let run: Arc<Runner<I, O>> = Arc::new(move |inputs| run(inputs).map_err(|err| format!("{err:#}")));
        let stats = Arc::new(BatchStats::default());
        let mut workers = Vec::with_capacity(config.workers);
        for i in 0..config.workers {
            let (rx, run, stats) = (rx.clone(), run.clone(), stats.clone());
            let handle = std::thread::Builder::new()
                .name(format!("batch-{i}"))
                .spawn(move || worker(&rx, &*run, &stats, config.max, config.wait))
                .map_err(|e| Error::Spawn { index: i, message: e.to_string() })?;
            workers.push(handle);
        }
        Ok(Self { queue: Some(tx), workers, stats, config })
    }

    /// Computes `input` in the next batch with room and returns its own output; blocks.
    ///
    /// # Errors
    /// [`BatchError::Cancelled`] when `cancel` fires before the batch ran (or while waiting),
    /// [`BatchError::Failed`] when the batch's runner failed, [`BatchError::Stopped`] when the
    /// batcher is gone.
    pub fn submit(&self, input: I, cancel: &Cancel) -> Result<O, BatchError> {
        if cancel.is_cancelled() {
            return Err(BatchError::Cancelled);
        }
        let queue = self.queue.as_ref().ok_or(BatchError::Stopped)?;
        let (reply, answer) = sync_channel(1);
        let mut job = Job { input, cancel: cancel.clone(), reply };
        // A full queue is waited out in short steps so that a caller who leaves stops waiting.
        loop {
            match queue.try_send(job) {
                Ok(()) => break,
                Err(TrySendError::Full(back)) => {
                    if cancel.is_cancelled() {
                        return Err(BatchError::Cancelled);
                    }
                    job = back;
                    std::thread::sleep(POLL);
                }
                Err(TrySendError::Disconnected(_)) => return Err(BatchError::Stopped),
            }
        }
        loop {
            match answer.recv_timeout(POLL) {
                Ok(result) => return result,
                Err(RecvTimeoutError::Timeout) => {
                    if cancel.is_cancelled() {
                        return Err(BatchError::Cancelled);
                    }
                }
                Err(RecvTimeoutError::Disconnected) => return Err(BatchError::Stopped),
            }
        }
    }
}

impl<I, O> Batcher<I, O> {
    pub fn stats(&self) -> BatchStatsSnapshot {
        self.stats.snapshot()
    }

    pub fn config(&self) -> BatchConfig {
        self.config
    }
}

/// Closing the queue lets the workers finish what is queued, then they exit and are joined.
impl<I, O> Drop for Batcher<I, O> {
    fn drop(&mut self) {
        self.queue = None;
        for handle in self.workers.drain(..) {
            let _ = handle.join();
        }
    }
}

fn worker<I, O>(queue: &Mutex<Receiver<Job<I, O>>>, run: &Runner<I, O>, stats: &BatchStats, max: usize, wait: Duration) {
    while let Some(batch) = collect(queue, stats, max, wait) {
        // A caller may have left while the batch filled.
        let (live, gone): (Vec<_>, Vec<_>) = batch.into_iter().partition(|job| !job.cancel.is_cancelled());
        for job in gone {
            stats.cancelled.fetch_add(1, Ordering::Relaxed);
            let _ = job.reply.send(Err(BatchError::Cancelled));
        }
        if live.is_empty() {
            continue;
        }
        let n = live.len();
        stats.batches.fetch_add(1, Ordering::Relaxed);
        stats.inputs.fetch_add(n as u64, Ordering::Relaxed);
        stats.largest.fetch_max(n, Ordering::Relaxed);
        metrics::histogram!(BATCH_SIZE_METRIC).record(n as f64);

        let (inputs, replies): (Vec<I>, Vec<_>) = live.into_iter().map(|job| (job.input, job.reply)).unzip();
        let outcome = match catch_unwind(AssertUnwindSafe(|| run(inputs))) {
            Ok(Ok(outputs)) if outputs.len() == n => Ok(outputs),
            Ok(Ok(outputs)) => Err(format!("the network returned {} outputs for a batch of {n}", outputs.len())),
            Ok(Err(message)) => Err(message),
            Err(_) => Err("the network call panicked".to_owned()),
        };
        match outcome {
            Ok(outputs) => {
                for (reply, output) in replies.into_iter().zip(outputs) {
                    // A caller that stopped waiting dropped its receiver: nothing to do.
                    let _ = reply.send(Ok(output));
                }
            }
            Err(message) => {
                tracing::warn!(batch = n, error = %message, "batched network call failed");
                for reply in replies {
                    let _ = reply.send(Err(BatchError::Failed(message.clone())));
                }
            }
        }
    }
}

/// Blocks for the first job, then gathers more until `max` or `wait` after the first; `None` when
/// the queue is closed and empty. A job whose caller has left is answered and gives up its seat
/// (checked on arrival and whenever another job arrives), so it cannot hold up a batch.
fn collect<I, O>(queue: &Mutex<Receiver<Job<I, O>>>, stats: &BatchStats, max: usize, wait: Duration) -> Option<Vec<Job<I, O>>> {
    // One worker collects at a time; the others wait here (or compute their batch).
    let queue = queue.lock().unwrap_or_else(PoisonError::into_inner);
    let mut batch: Vec<Job<I, O>> = Vec::with_capacity(max);
    let prune = |batch: &mut Vec<Job<I, O>>| {
        let mut i = 0;
        while i < batch.len() {
            if batch[i].cancel.is_cancelled() {
                let job = batch.swap_remove(i);
                stats.cancelled.fetch_add(1, Ordering::Relaxed);
                let _ = job.reply.send(Err(BatchError::Cancelled));
            } else {
                i += 1;
            }
        }
    };
    'batch: loop {
        while batch.is_empty() {
            batch.push(queue.recv().ok()?);
            prune(&mut batch);
        }
        let until = Instant::now() + wait;
        while batch.len() < max {
            // Whatever is already queued joins without waiting.
            let next = match queue.try_recv() {
                Ok(job) => Ok(job),
                Err(_) => {
                    let left = until.saturating_duration_since(Instant::now());
                    if left.is_zero() {
                        break;
                    }
                    queue.recv_timeout(left)
                }
            };
            let arrived = next.is_ok();
            if let Ok(job) = next {
                batch.push(job);
            }
            prune(&mut batch);
            if batch.is_empty() {
                // Everyone waiting left: start over with the next arrival.
                continue 'batch;
            }
            if !arrived {
                break;
            }
        }
        return Some(batch);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Barrier;

    /// A runner that doubles its inputs and logs each batch's size.
    fn doubling(log: Arc<Mutex<Vec<usize>>>) -> impl Fn(Vec<u32>) -> anyhow::Result<Vec<u32>> + Send + Sync + 'static {
        move |inputs: Vec<u32>| {
            log.lock().unwrap().push(inputs.len());
            Ok(inputs.into_iter().map(|x| 2 * x).collect())
        }
    }

    /// `n` callers submit at the same moment; each result is paired with its input.
    fn concurrent(batcher: &Batcher<u32, u32>, n: u32) -> Vec<(u32, Result<u32, BatchError>)> {
        let barrier = Barrier::new(n as usize);
        std::thread::scope(|s| {
            let handles: Vec<_> = (0..n)
                .map(|i| {
                    let barrier = &barrier;
                    s.spawn(move || {
                        barrier.wait();
                        (i, batcher.submit(i, &Cancel::never()))
                    })
                })
                .collect();
            handles.into_iter().map(|h| h.join().unwrap()).collect()
        })
    }

    #[test]
    fn concurrent_callers_share_batches_and_each_gets_its_own_answer() {
        let log = Arc::new(Mutex::new(Vec::new()));
        // A long wait: a batch closes as soon as it is full, so the test is not slowed by it.
        let batcher = Batcher::start(BatchConfig::new(4, Duration::from_secs(10), 1), doubling(log.clone())).unwrap();
        let results = concurrent(&batcher, 8);
        for (i, r) in results {
            assert_eq!(r, Ok(2 * i), "caller {i} got another caller's answer");
        }
        let sizes = log.lock().unwrap().clone();
        assert_eq!(sizes.iter().sum::<usize>(), 8, "{sizes:?}");
        assert!(sizes.iter().all(|&n| (1..=4).contains(&n)), "batch over the maximum: {sizes:?}");
        let stats = batcher.stats();
        assert_eq!((stats.inputs, stats.batches as usize), (8, sizes.len()));
        assert!(stats.largest > 1, "no batching happened: {sizes:?}");
    }

    #[test]
    fn batch_max_one_runs_every_input_alone() {
        let log = Arc::new(Mutex::new(Vec::new()));
        let batcher = Batcher::start(BatchConfig::new(1, Duration::from_secs(10), 2), doubling(log.clone())).unwrap();
        for (i, r) in concurrent(&batcher, 6) {
            assert_eq!(r, Ok(2 * i));
        }
        assert_eq!(*log.lock().unwrap(), vec![1; 6]);
        assert_eq!(batcher.stats().largest, 1);
    }

    #[test]
    fn a_lone_caller_is_answered_after_the_wait_not_held_for_a_full_batch() {
        let log = Arc::new(Mutex::new(Vec::new()));
        let batcher = Batcher::start(BatchConfig::new(8, Duration::from_millis(20), 1), doubling(log.clone())).unwrap();
        assert_eq!(batcher.submit(21, &Cancel::never()), Ok(42));
        assert_eq!(*log.lock().unwrap(), vec![1]);
    }

    #[test]
    fn cancelled_callers_take_no_seat_and_are_not_computed() {
        // Input 0 holds the only worker until the test releases it, so that the jobs behind it
        // are queued when one of their callers leaves.
        let (release, gate) = sync_channel::<()>(0);
        let gate = Mutex::new(gate);
        let log = Arc::new(Mutex::new(Vec::new()));
        let seen = log.clone();
        let batcher = Batcher::start(BatchConfig::new(4, Duration::from_millis(1), 1), move |inputs: Vec<u32>| {
            if inputs.contains(&0) {
                let _ = gate.lock().unwrap().recv();
            }
            seen.lock().unwrap().extend(inputs.iter().copied());
            Ok::<_, std::convert::Infallible>(inputs.into_iter().map(|x| 2 * x).collect())
        })
        .unwrap();
        // Already cancelled: refused before queueing.
        let (gone, guard) = Cancel::on_drop(None);
        drop(guard);
        assert_eq!(batcher.submit(1, &gone), Err(BatchError::Cancelled));
        let expired = Cancel::at(Instant::now());
        assert_eq!(batcher.submit(1, &expired), Err(BatchError::Cancelled));
        // Cancelled while queued: answered at once, dropped before any batch runs, the others
        // are computed.
        let (leaving, leaves) = Cancel::on_drop(None);
        let results = std::thread::scope(|s| {
            let blocker = s.spawn(|| batcher.submit(0, &Cancel::never()));
            while batcher.stats().batches == 0 {
                std::thread::sleep(Duration::from_millis(1));
            }
            let quitter = s.spawn(|| batcher.submit(100, &leaving));
            let stayer = s.spawn(|| batcher.submit(7, &Cancel::never()));
            drop(leaves);
            let quit = quitter.join().unwrap();
            release.send(()).unwrap();
            (blocker.join().unwrap(), quit, stayer.join().unwrap())
        });
        assert_eq!(results, (Ok(0), Err(BatchError::Cancelled), Ok(14)));
        assert!(!log.lock().unwrap().contains(&100), "the cancelled input was computed: {:?}", log.lock().unwrap());
    }

    #[test]
    fn a_caller_who_left_while_its_batch_filled_gives_up_its_seat() {
        let log = Arc::new(Mutex::new(Vec::new()));
        let seen = log.clone();
        // A batch of 2 that would wait 10 s for its second seat.
        let batcher = Batcher::start(BatchConfig::new(2, Duration::from_secs(10), 1), move |inputs: Vec<u32>| {
            seen.lock().unwrap().push(inputs.clone());
            Ok::<_, std::convert::Infallible>(inputs)
        })
        .unwrap();
        let (leaving, leaves) = Cancel::on_drop(None);
        let results = std::thread::scope(|s| {
            let quitter = s.spawn(|| batcher.submit(100, &leaving));
            // The quitter is queued or already seated when it leaves.
            std::thread::sleep(Duration::from_millis(20));
            drop(leaves);
            let quit = quitter.join().unwrap();
            let a = s.spawn(|| batcher.submit(7, &Cancel::never()));
            let b = s.spawn(|| batcher.submit(8, &Cancel::never()));
            (quit, a.join().unwrap(), b.join().unwrap())
        });
        assert_eq!(results, (Err(BatchError::Cancelled), Ok(7), Ok(8)));
        // One full batch of the two who stayed: the quitter neither ran nor kept a seat.
        let mut batches = log.lock().unwrap().clone();
        batches.iter_mut().for_each(|b| b.sort_unstable());
        assert_eq!(batches, vec![vec![7, 8]]);
        assert_eq!(batcher.stats().cancelled, 1);
    }

    #[test]
    fn a_failing_or_panicking_runner_answers_every_caller_and_the_batcher_goes_on() {
        let calls = Arc::new(AtomicUsize::new(0));
        let counter = calls.clone();
        let batcher = Batcher::start(BatchConfig::new(4, Duration::from_millis(1), 1), move |inputs: Vec<u32>| {
            match counter.fetch_add(1, Ordering::Relaxed) {
                0 => anyhow::bail!("out of memory"),
                1 => panic!("boom"),
                2 => Ok(vec![0; inputs.len() + 1]),
                _ => Ok(inputs),
            }
        })
        .unwrap();
        assert!(matches!(batcher.submit(1, &Cancel::never()), Err(BatchError::Failed(m)) if m.contains("out of memory")));
        assert!(matches!(batcher.submit(1, &Cancel::never()), Err(BatchError::Failed(m)) if m.contains("panicked")));
        assert!(matches!(batcher.submit(1, &Cancel::never()), Err(BatchError::Failed(m)) if m.contains("2 outputs for a batch of 1")));
        assert_eq!(batcher.submit(5, &Cancel::never()), Ok(5));
    }

    #[test]
    fn dropping_the_batcher_finishes_queued_work_and_joins() {
        let log = Arc::new(Mutex::new(Vec::new()));
        let batcher = Arc::new(Batcher::start(BatchConfig::new(2, Duration::from_millis(1), 1), doubling(log.clone())).unwrap());
        let handles: Vec<_> = (0..4)
            .map(|i| {
                let b = batcher.clone();
                std::thread::spawn(move || b.submit(i, &Cancel::never()))
            })
            .collect();
        let results: Vec<_> = handles.into_iter().map(|h| h.join().unwrap()).collect();
        assert!(results.iter().all(Result::is_ok), "{results:?}");
        drop(Arc::try_unwrap(batcher).ok().expect("last reference"));
        assert_eq!(log.lock().unwrap().iter().sum::<usize>(), 4);
    }

    #[test]
    fn zero_sizes_are_refused() {
        let echo = |v| Ok::<_, std::convert::Infallible>(v);
        assert!(Batcher::<u32, u32>::start(BatchConfig::new(0, Duration::ZERO, 1), echo).is_err());
        assert!(Batcher::<u32, u32>::start(BatchConfig::new(1, Duration::ZERO, 0), echo).is_err());
    }
}
