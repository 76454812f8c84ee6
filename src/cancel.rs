//! One cancellation for a request: a flag raised when its caller goes away (tonic drops the call:
//! client gone, deadline passed) and/or a deadline, checked at the stages worth stopping before
//! (decoding, the pipeline, a seat in a network batch).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

/// When a caller no longer wants its answer. Cheap to clone; the default never fires.
#[derive(Clone, Debug, Default)]
pub struct Cancel {
    flag: Option<Arc<AtomicBool>>,
    deadline: Option<Instant>,
}

/// Why a request stopped before `stage`.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum Cancelled {
    #[error("the caller left (cancelled or past its deadline) before {stage}")]
    Left { stage: &'static str },
    #[error("the deadline passed before {stage}")]
    Deadline { stage: &'static str },
}

impl Cancel {
    /// Never fires.
    pub fn never() -> Self {
        Self::default()
    }

    /// Fires once `deadline` passes (never without one), or once the returned guard is dropped
    /// while still armed.
    pub fn on_drop(deadline: Option<Instant>) -> (Self, CancelOnDrop) {
        let flag = Arc::new(AtomicBool::new(false));
        (Self { flag: Some(flag.clone()), deadline }, CancelOnDrop { flag, armed: true })
    }

    /// Fires once `deadline` passes.
    pub fn at(deadline: Instant) -> Self {
        Self { flag: None, deadline: Some(deadline) }
    }

    pub fn is_cancelled(&self) -> bool {
        self.check("").is_err()
    }

    /// `Err` naming `stage` once the caller left or the deadline passed.
    pub fn check(&self, stage: &'static str) -> Result<(), Cancelled> {
        if self.flag.as_ref().is_some_and(|f| f.load(Ordering::Relaxed)) {
            return Err(Cancelled::Left { stage });
        }
        if self.deadline.is_some_and(|d| Instant::now() >= d) {
            return Err(Cancelled::Deadline { stage });
        }
        Ok(())
    }
}

/// Fires its [`Cancel`] on drop unless disarmed (the handler finished normally): held by the
/// async handler, whose future tonic drops when the call goes away.
#[derive(Debug)]
pub struct CancelOnDrop {
    flag: Arc<AtomicBool>,
    armed: bool,
}

impl CancelOnDrop {
    pub fn disarm(mut self) {
        self.armed = false;
    }
}

impl Drop for CancelOnDrop {
    fn drop(&mut self) {
        if self.armed {
            self.flag.store(true, Ordering::Relaxed);
        }
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;

    #[test]
    fn dropping_an_armed_guard_fires_and_a_disarmed_one_does_not() {
        let (cancel, guard) = Cancel::on_drop(None);
        assert_eq!(cancel.check("decoding"), Ok(()));
        drop(guard);
        assert_eq!(cancel.check("decoding"), Err(Cancelled::Left { stage: "decoding" }));
        assert!(cancel.clone().is_cancelled());
        let (cancel, guard) = Cancel::on_drop(None);
        guard.disarm();
        assert!(!cancel.is_cancelled());
    }

    #[test]
    fn a_passed_deadline_fires_and_names_the_stage() {
        let past = Instant::now() - Duration::from_millis(1);
        assert_eq!(Cancel::at(past).check("the pipeline"), Err(Cancelled::Deadline { stage: "the pipeline" }));
        assert!(Cancel::at(past).check("the pipeline").unwrap_err().to_string().contains("deadline passed before the pipeline"));
        let (cancel, _guard) = Cancel::on_drop(Some(Instant::now() + Duration::from_secs(60)));
        assert!(!cancel.is_cancelled());
        assert!(!Cancel::never().is_cancelled());
    }
}
