//! Any [`Solver`] on its own thread, fed through crossbeam channels, so the caller (a game frame) never
//! waits on inference.
//!
//! At most one batch is queued behind the one being solved. When the solver falls behind, a newer
//! submission replaces the queued one, which is dropped and counted ([`WorkerStats::dropped`]): the
//! newest measurement always wins and nothing queues forever. Results come back in submission order
//! through [`SolverWorker::drain`], each with its latency (submission to result).
//!
//! A batch may hold several frames of one subject (a game frame that covers two capture frames): they are
//! solved in order, in rounds in which each subject appears once, so batched solvers still batch.

use super::{Pose, Reconstructs, SolveError, Solver, SubjectId};
use crate::pwd::PwdFrame;
use crossbeam_channel::{Receiver, Sender, TrySendError, bounded, unbounded};
use std::panic::AssertUnwindSafe;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

struct Job {
    seq: u64,
    frames: Vec<(SubjectId, PwdFrame)>,
    submitted: Instant,
}

/// One solved batch.
#[derive(Debug, Clone)]
pub struct WorkerOutput {
    /// Submission number (starts at 0, counts dropped batches too).
    pub seq: u64,
    /// Each subject's result, in the batch's order.
    pub results: Vec<(SubjectId, Result<Pose, SolveError>)>,
    /// From submission to result.
    pub latency: Duration,
    /// Time the solver itself took.
    pub compute: Duration,
}

/// Counters of a worker.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct WorkerStats {
    /// Batches submitted.
    pub submitted: u64,
    /// Batches solved and returned.
    pub completed: u64,
    /// Batches dropped because a newer one replaced them in the queue.
    pub dropped: u64,
}

/// A solver running on a worker thread.
pub struct SolverWorker {
    jobs: Sender<Job>,
    /// The queue's other end, used only to take back a stale job when a newer one arrives.
    stale: Receiver<Job>,
    resets: Sender<SubjectId>,
    done: Receiver<WorkerOutput>,
    thread: Option<JoinHandle<()>>,
    stats: WorkerStats,
    next_seq: u64,
    name: String,
    reconstructs: Reconstructs,
}

impl SolverWorker {
    /// Moves `solver` onto a new thread.
    pub fn spawn(solver: Box<dyn Solver>) -> Self {
        let name = solver.name();
        let reconstructs = solver.reconstructs();
        Self::spawn_with(&name, reconstructs, move || Ok(solver))
    }

    /// Builds the solver on the new thread (loading a model can take a while; the caller must not wait).
    /// If `make` fails, every batch is answered with its error.
    pub fn spawn_with(
        name: &str,
        reconstructs: Reconstructs,
        make: impl FnOnce() -> Result<Box<dyn Solver>, String> + Send + 'static,
    ) -> Self {
        let (jobs, job_rx) = bounded::<Job>(1);
        let (resets, reset_rx) = unbounded::<SubjectId>();
        let (done_tx, done) = unbounded::<WorkerOutput>();
        let stale = job_rx.clone();
        let thread = std::thread::Builder::new()
            .name("wip-mocap-solver".into())
            .spawn(move || {
                let mut solver = make();
                for job in job_rx.iter() {
                    let t0 = Instant::now();
                    let results = match &mut solver {
                        Ok(solver) => {
                            for s in reset_rx.try_iter() {
                                solver.reset(s);
                            }
                            solve_in_rounds(solver.as_mut(), &job.frames)
                        }
                        Err(why) => job
                            .frames
                            .iter()
                            .map(|(s, _)| (*s, Err(SolveError::Runtime(why.clone()))))
                            .collect(),
                    };
                    let out = WorkerOutput {
                        seq: job.seq,
                        results,
                        latency: job.submitted.elapsed(),
                        compute: t0.elapsed(),
                    };
                    if done_tx.send(out).is_err() {
                        return;
                    }
                }
            })
            .expect("spawning a thread");
        Self {
            jobs,
            stale,
            resets,
            done,
            thread: Some(thread),
            stats: WorkerStats::default(),
            next_seq: 0,
            name: name.to_string(),
            reconstructs,
        }
    }

    /// Queues one batch without blocking; returns `false` if an older queued batch was dropped for it.
    pub fn submit(&mut self, frames: Vec<(SubjectId, PwdFrame)>) -> bool {
        let mut job = Job {
            seq: self.next_seq,
            frames,
            submitted: Instant::now(),
        };
        self.next_seq += 1;
        self.stats.submitted += 1;
        let mut replaced = false;
        loop {
            match self.jobs.try_send(job) {
                Ok(()) => return !replaced,
                Err(TrySendError::Full(j)) => {
                    job = j;
                    if self.stale.try_recv().is_ok() {
                        self.stats.dropped += 1;
                        replaced = true;
                    }
                }
                Err(TrySendError::Disconnected(_)) => {
                    self.stats.dropped += 1;
                    return false;
                }
            }
        }
    }

    /// Forgets a subject's state before the next batch is solved.
    pub fn reset(&self, subject: SubjectId) {
        let _ = self.resets.send(subject);
    }

    /// Every batch solved since the last call, oldest first.
    pub fn drain(&mut self) -> Vec<WorkerOutput> {
        let out: Vec<WorkerOutput> = self.done.try_iter().collect();
        self.stats.completed += out.len() as u64;
        out
    }

    /// Waits up to `timeout` for the next solved batch (for offline tools and tests; games use `drain`).
    pub fn recv_timeout(&mut self, timeout: Duration) -> Option<WorkerOutput> {
        let out = self.done.recv_timeout(timeout).ok();
        self.stats.completed += u64::from(out.is_some());
        out
    }

    /// Counters so far.
    pub fn stats(&self) -> WorkerStats {
        self.stats
    }

    /// Batches submitted and neither returned nor dropped yet.
    pub fn in_flight(&self) -> u64 {
        self.stats.submitted - self.stats.completed - self.stats.dropped
    }

    /// The solver's name.
    pub fn solver_name(&self) -> &str {
        &self.name
    }

    /// What the solver's poses contain.
    pub fn reconstructs(&self) -> Reconstructs {
        self.reconstructs
    }
}

/// Solves a batch in rounds in which each subject appears at most once; a panic becomes an error for the
/// round's subjects (which are reset) instead of ending the thread.
fn solve_in_rounds(
    solver: &mut dyn Solver,
    frames: &[(SubjectId, PwdFrame)],
) -> Vec<(SubjectId, Result<Pose, SolveError>)> {
    let mut results: Vec<Option<Result<Pose, SolveError>>> = vec![None; frames.len()];
    let mut round_of = vec![0usize; frames.len()];
    let mut seen: std::collections::HashMap<SubjectId, usize> = std::collections::HashMap::new();
    for (k, (s, _)) in frames.iter().enumerate() {
        let r = seen.entry(*s).or_insert(0);
        round_of[k] = *r;
        *r += 1;
    }
    let rounds = round_of.iter().max().map_or(0, |r| r + 1);
    for round in 0..rounds {
        let idx: Vec<usize> = (0..frames.len())
            .filter(|&k| round_of[k] == round)
            .collect();
        let refs: Vec<(SubjectId, &PwdFrame)> =
            idx.iter().map(|&k| (frames[k].0, &frames[k].1)).collect();
        match std::panic::catch_unwind(AssertUnwindSafe(|| solver.step_many(&refs))) {
            Ok(r) => {
                for (&k, res) in idx.iter().zip(r) {
                    results[k] = Some(res);
                }
            }
            Err(_) => {
                for &k in &idx {
                    solver.reset(frames[k].0);
                    results[k] = Some(Err(SolveError::Runtime("the solver panicked".into())));
                }
            }
        }
    }
    frames
        .iter()
        .zip(results)
        .map(|((s, _), r)| {
            (
                *s,
                r.unwrap_or(Err(SolveError::Runtime("internal: no result".into()))),
            )
        })
        .collect()
}

impl Drop for SolverWorker {
    fn drop(&mut self) {
        // Closing the queue ends the thread's loop after the batch in hand.
        let (closed, _) = bounded(0);
        drop(std::mem::replace(&mut self.jobs, closed));
        let (_, closed) = unbounded();
        drop(std::mem::replace(&mut self.stale, closed));
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::skeleton::{Anchors, SensorLayout};
    use crate::solve::MdsProcrustes;

    /// A solver that falls behind on purpose: each step says it has started, then waits for the test to
    /// let it finish, so the test decides the order of events instead of the machine's speed.
    struct Gated {
        inner: MdsProcrustes,
        started: Sender<()>,
        finish: Receiver<()>,
    }

    impl Solver for Gated {
        fn name(&self) -> String {
            "gated".into()
        }
        fn reconstructs(&self) -> Reconstructs {
            Reconstructs::SitesOnly
        }
        fn step(&mut self, s: SubjectId, f: &PwdFrame) -> Result<Pose, SolveError> {
            self.started.send(()).unwrap();
            self.finish.recv().unwrap();
            self.inner.step(s, f)
        }
        fn reset(&mut self, s: SubjectId) {
            self.inner.reset(s)
        }
    }

    fn frame(t: f64) -> PwdFrame {
        let a = Anchors::square(3.0);
        let sites: Vec<glam::DVec3> = (0..6)
            .map(|k| glam::DVec3::new(1.0 + 0.1 * k as f64, 0.2 + 0.3 * k as f64, 1.5))
            .collect();
        PwdFrame::from_positions(t, &sites, &a)
    }

    #[test]
    fn a_slow_solver_drops_queued_batches_and_never_blocks_the_caller() {
        let (started_tx, started) = unbounded();
        let (finish, finish_rx) = unbounded();
        let gated = Gated {
            inner: MdsProcrustes::new(SensorLayout::feet(), Anchors::square(3.0)),
            started: started_tx,
            finish: finish_rx,
        };
        let mut w = SolverWorker::spawn(Box::new(gated));
        w.submit(vec![(0, frame(0.0))]);
        // Batch 0 is being solved (and held there); 1..19 arrive while the solver is busy.
        started.recv_timeout(Duration::from_secs(60)).unwrap();
        // Submitting must not wait for the busy solver: were it to block, this thread would hang on
        // batch 2 (the solver never finishes until told), and the hang detector below reports it.
        let (submitted_tx, submitted) = unbounded();
        let submitter = std::thread::spawn(move || {
            for k in 1..20 {
                w.submit(vec![(0, frame(k as f64 / 30.0))]);
            }
            submitted_tx.send(()).unwrap();
            w
        });
        submitted
            .recv_timeout(Duration::from_secs(60))
            .expect("submit blocked behind a busy solver");
        let mut w = submitter.join().unwrap();
        // Let the solver finish batch 0 and then the newest.
        finish.send(()).unwrap();
        finish.send(()).unwrap();
        let mut got = Vec::new();
        while got.len() < 2 {
            got.push(
                w.recv_timeout(Duration::from_secs(60))
                    .expect("two results come back"),
            );
        }
        let st = w.stats();
        // Exactly: batch 0 solved, 1..18 each replaced in the one-slot queue by the next, 19 solved.
        assert_eq!(
            (st.submitted, st.completed, st.dropped),
            (20, 2, 18),
            "{st:?}"
        );
        assert_eq!(got.iter().map(|o| o.seq).collect::<Vec<_>>(), [0, 19]);
        assert!(got.iter().all(|o| o.results[0].1.is_ok()));
    }

    struct Panics;

    impl Solver for Panics {
        fn name(&self) -> String {
            "panics".into()
        }
        fn reconstructs(&self) -> Reconstructs {
            Reconstructs::SitesOnly
        }
        fn step(&mut self, _: SubjectId, _: &PwdFrame) -> Result<Pose, SolveError> {
            panic!("boom")
        }
        fn reset(&mut self, _: SubjectId) {}
    }

    #[test]
    fn several_frames_of_one_subject_are_solved_in_order() {
        let mut w = SolverWorker::spawn(Box::new(MdsProcrustes::new(
            SensorLayout::feet(),
            Anchors::square(3.0),
        )));
        w.submit(vec![(0, frame(0.0)), (1, frame(0.0)), (0, frame(0.1))]);
        let o = w.recv_timeout(Duration::from_secs(5)).unwrap();
        let subjects: Vec<u32> = o.results.iter().map(|r| r.0).collect();
        assert_eq!(subjects, vec![0, 1, 0]);
        assert_eq!(o.results[2].1.as_ref().unwrap().t, 0.1);
    }

    #[test]
    fn a_solver_that_cannot_be_built_answers_with_its_error() {
        let mut w = SolverWorker::spawn_with("broken", Reconstructs::FullBody, || {
            Err("model.onnx: missing".into())
        });
        w.submit(vec![(0, frame(0.0))]);
        let o = w.recv_timeout(Duration::from_secs(5)).unwrap();
        assert!(matches!(&o.results[0].1, Err(SolveError::Runtime(m)) if m.contains("missing")));
    }

    #[test]
    fn a_panicking_solver_reports_an_error_and_keeps_serving() {
        let mut w = SolverWorker::spawn(Box::new(Panics));
        for k in 0..2 {
            w.submit(vec![(3, frame(k as f64))]);
            let o = w.recv_timeout(Duration::from_secs(5)).expect("a result");
            assert!(
                matches!(&o.results[0].1, Err(SolveError::Runtime(m)) if m.contains("panicked"))
            );
        }
    }
}
