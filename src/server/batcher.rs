//! Dynamic batching: frames from every request to one model join one queue. A batch leaves as
//! soon as an inference worker is idle (continuous batching: with the default `max_delay` of
//! 0 nothing waits while a worker could run it), holding up to `max_batch` frames; while every
//! worker is busy the queue fills, so batches grow with the load. A `max_delay` above 0 makes
//! an idle worker wait up to that long after the oldest frame for a fuller batch (Triton's
//! `max_queue_delay`). A frame set is never split across batches when it fits in one; a set
//! larger than `max_batch` fills whole batches of its own.
//!
//! [`BatchQueue`] is the pure state (no clocks, no channels: the caller passes `now`), unit
//! tested directly; [`run`] is the actor around it that owns the queue, waits for an idle
//! inference worker and hands it the batch.

use std::collections::VecDeque;
use std::sync::Arc;
use std::time::Duration;

use tokio::sync::{Semaphore, mpsc};
use tokio::time::Instant;

/// What the queue needs to know about a queued frame.
pub trait Pending {
    /// The client is gone (its request was dropped): the frame is discarded, not run.
    fn is_cancelled(&self) -> bool;
    /// The frame must have started inference by then.
    fn deadline(&self) -> Option<Instant>;
    /// Model inputs the frame takes in a batch (a tiled frame: one per window).
    fn slots(&self) -> usize {
        1
    }
}

struct Set<T> {
    frames: VecDeque<T>,
    /// Model inputs the set had when it arrived (a set is split only when larger than a batch).
    size: usize,
    arrived: Instant,
}

/// Frames taken out of the queue.
pub struct Taken<T> {
    /// The batch to run, in arrival order.
    pub batch: Vec<T>,
    /// Frames whose deadline passed while queued: answer them with an error.
    pub expired: Vec<T>,
    /// Frames whose client went away: drop them.
    pub cancelled: usize,
}

pub struct BatchQueue<T> {
    sets: VecDeque<Set<T>>,
    /// Model inputs waiting (a frame's [`Pending::slots`] each); batches hold at most
    /// `max_batch` of them, or one frame that takes more.
    frames: usize,
    max_batch: usize,
    max_delay: Duration,
}

impl<T: Pending> BatchQueue<T> {
    pub fn new(max_batch: usize, max_delay: Duration) -> Self {
        BatchQueue {
            sets: VecDeque::new(),
            frames: 0,
            max_batch: max_batch.max(1),
            max_delay,
        }
    }

    /// Model inputs waiting (frames, when none is tiled).
    pub fn len(&self) -> usize {
        self.frames
    }

    pub fn is_empty(&self) -> bool {
        self.frames == 0
    }

    /// Queues one frame set (all frames of one request).
    pub fn push(&mut self, frames: Vec<T>, now: Instant) {
        if frames.is_empty() {
            return;
        }
        let size = frames.iter().map(Pending::slots).sum();
        self.frames += size;
        self.sets.push_back(Set {
            size,
            frames: frames.into(),
            arrived: now,
        });
    }

    /// When the oldest waiting frame's delay runs out.
    pub fn due(&self) -> Option<Instant> {
        self.sets.front().map(|s| s.arrived + self.max_delay)
    }

    /// Whether a batch should leave now: a full batch is waiting, or the oldest frame has
    /// waited `max_delay`.
    pub fn ready(&self, now: Instant) -> bool {
        self.frames >= self.max_batch || self.due().is_some_and(|d| now >= d)
    }

    /// Takes the next batch: whole sets in arrival order while they fit; a set larger than a
    /// batch is cut into batch-size pieces. Cancelled and expired frames are removed on the way.
    pub fn take(&mut self, now: Instant) -> Taken<T> {
        self.take_at_most(now, self.max_batch)
    }

    /// Takes this worker's share when `workers` are idle: a batch of at most ⌈waiting /
    /// workers⌉ frames, so that idle workers split what waits (a four-camera set on two idle
    /// single-thread sessions runs as two batches of two, side by side) instead of one worker
    /// running it all while the other waits. With one idle worker this is [`BatchQueue::take`].
    pub fn take_share(&mut self, now: Instant, workers: usize) -> Taken<T> {
        let share = self.frames.div_ceil(workers.max(1));
        self.take_at_most(now, share.clamp(1, self.max_batch))
    }

    fn take_at_most(&mut self, now: Instant, limit: usize) -> Taken<T> {
        let mut out = Taken {
            batch: Vec::new(),
            expired: Vec::new(),
            cancelled: 0,
        };
        // Model inputs in `out.batch`.
        let mut taken = 0;
        while let Some(set) = self.sets.front_mut() {
            // Drop what can no longer run, so it neither takes room nor holds a set back.
            let mut live = VecDeque::with_capacity(set.frames.len());
            for f in set.frames.drain(..) {
                if f.is_cancelled() {
                    out.cancelled += 1;
                    self.frames -= f.slots();
                } else if f.deadline().is_some_and(|d| now >= d) {
                    self.frames -= f.slots();
                    out.expired.push(f);
                } else {
                    live.push_back(f);
                }
            }
            set.frames = live;
            if set.frames.is_empty() {
                self.sets.pop_front();
                continue;
            }
            let room = limit.saturating_sub(taken);
            let need: usize = set.frames.iter().map(Pending::slots).sum();
            if need <= room {
                self.frames -= need;
                taken += need;
                out.batch.extend(set.frames.drain(..));
                self.sets.pop_front();
            } else if out.batch.is_empty() || set.size > limit {
                // Too big for any batch: fill this one (at least one frame, however many
                // inputs it takes) and leave the rest at the front.
                while let Some(f) = set.frames.front() {
                    let s = f.slots();
                    if !out.batch.is_empty() && taken + s > limit {
                        break;
                    }
                    if let Some(f) = set.frames.pop_front() {
                        self.frames -= s;
                        taken += s;
                        out.batch.push(f);
                    }
                }
                if set.frames.is_empty() {
                    self.sets.pop_front();
                }
                break;
            } else {
                break;
            }
            if taken >= limit {
                break;
            }
        }
        out
    }
}

/// Where the actor's batches and dropped frames go: the model's inference workers
/// (`worker::Workers`) in the server, a recorder in the tests.
pub trait Downstream<T>: Send + 'static {
    /// Runs a batch on an idle worker (the actor has taken a worker permit for it).
    fn dispatch(&self, batch: Vec<T>);
    /// Answers frames whose deadline passed while they were queued.
    fn expired(&self, frames: Vec<T>);
    /// Counts frames dropped because their client went away.
    fn cancelled(&self, frames: usize);
    /// Reports the queue depth after each change.
    fn depth(&self, frames: usize);
}

/// The batching actor: receives frame sets, and whenever a worker is idle (`idle` has a
/// permit) and a batch is ready, takes the batch and dispatches it. While every worker is busy
/// the queue keeps filling, so batches grow under load. Ends when every sender is gone and
/// the queue is empty (accepted work is always run).
pub async fn run<T: Pending + Send + 'static>(
    mut rx: mpsc::Receiver<Vec<T>>,
    idle: Arc<Semaphore>,
    max_batch: usize,
    max_delay: Duration,
    downstream: impl Downstream<T>,
) {
    let mut queue = BatchQueue::new(max_batch, max_delay);
    let mut open = true;
    loop {
        if queue.is_empty() {
            if !open {
                break;
            }
            match rx.recv().await {
                Some(set) => queue.push(set, Instant::now()),
                None => open = false,
            }
            downstream.depth(queue.len());
            continue;
        }
        // Wait for an idle worker, still taking new frames.
        let permit = tokio::select! {
            p = idle.clone().acquire_owned() => match p {
                Ok(p) => p,
                Err(_) => break, // the service is gone
            },
            set = rx.recv(), if open => {
                match set {
                    Some(set) => queue.push(set, Instant::now()),
                    None => open = false,
                }
                downstream.depth(queue.len());
                continue;
            }
        };
        // With a worker in hand, wait until the batch is full or due (no wait once closed).
        while open && !queue.ready(Instant::now()) {
            let due = queue.due().unwrap_or_else(Instant::now);
            tokio::select! {
                _ = tokio::time::sleep_until(due) => {}
                set = rx.recv() => match set {
                    Some(set) => queue.push(set, Instant::now()),
                    None => open = false,
                },
            }
            downstream.depth(queue.len());
        }
        // Other idle workers share what waits; a busy pool leaves it all to this one.
        let taken = queue.take_share(Instant::now(), 1 + idle.available_permits());
        downstream.depth(queue.len());
        if taken.cancelled > 0 {
            downstream.cancelled(taken.cancelled);
        }
        if !taken.expired.is_empty() {
            downstream.expired(taken.expired);
        }
        if taken.batch.is_empty() {
            continue; // the permit goes back when dropped
        }
        // The worker gives the permit back when it is done.
        permit.forget();
        downstream.dispatch(taken.batch);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicBool, Ordering};

    #[derive(Debug)]
    struct F {
        id: u32,
        gone: Arc<AtomicBool>,
        deadline: Option<Instant>,
        slots: usize,
    }

    impl Pending for F {
        fn is_cancelled(&self) -> bool {
            self.gone.load(Ordering::Relaxed)
        }
        fn deadline(&self) -> Option<Instant> {
            self.deadline
        }
        fn slots(&self) -> usize {
            self.slots
        }
    }

    fn set(ids: std::ops::Range<u32>) -> Vec<F> {
        tiled(ids, 1)
    }

    /// Frames of `slots` model inputs each (tiled frames).
    fn tiled(ids: std::ops::Range<u32>, slots: usize) -> Vec<F> {
        ids.map(|id| F {
            id,
            gone: Arc::new(AtomicBool::new(false)),
            deadline: None,
            slots,
        })
        .collect()
    }

    fn ids(v: &[F]) -> Vec<u32> {
        v.iter().map(|f| f.id).collect()
    }

    const MS: Duration = Duration::from_millis(1);

    /// What the actor dispatched, and when.
    #[derive(Clone, Default)]
    struct Recorder {
        batches: Arc<std::sync::Mutex<Vec<Vec<u32>>>>,
        at: Arc<std::sync::Mutex<Vec<Instant>>>,
    }

    impl Downstream<F> for Recorder {
        fn dispatch(&self, b: Vec<F>) {
            self.batches.lock().unwrap().push(ids(&b));
            self.at.lock().unwrap().push(Instant::now());
        }
        fn expired(&self, _: Vec<F>) {}
        fn cancelled(&self, _: usize) {}
        fn depth(&self, _: usize) {}
    }

    /// An actor with `workers` idle permits, recording what it dispatches.
    fn actor(
        workers: usize,
        max_batch: usize,
        delay: Duration,
    ) -> (
        mpsc::Sender<Vec<F>>,
        Arc<Semaphore>,
        Recorder,
        tokio::task::JoinHandle<()>,
    ) {
        let (tx, rx) = mpsc::channel(64);
        let idle = Arc::new(Semaphore::new(workers));
        let rec = Recorder::default();
        let handle = tokio::spawn(run(rx, idle.clone(), max_batch, delay, rec.clone()));
        (tx, idle, rec, handle)
    }

    #[test]
    fn a_batch_leaves_when_full_or_due() {
        let t0 = Instant::now();
        let mut q = BatchQueue::new(8, 5 * MS);
        q.push(set(0..4), t0);
        assert!(!q.ready(t0));
        assert!(!q.ready(t0 + 4 * MS));
        assert!(
            q.ready(t0 + 5 * MS),
            "due after max_delay from the first frame"
        );
        q.push(set(4..8), t0 + MS);
        assert!(q.ready(t0 + MS), "full");
        let t = q.take(t0 + MS);
        assert_eq!(ids(&t.batch), (0..8).collect::<Vec<_>>());
        assert!(q.is_empty() && q.due().is_none());
    }

    #[test]
    fn frame_sets_are_not_split_when_they_fit() {
        let t0 = Instant::now();
        let mut q = BatchQueue::new(6, 5 * MS);
        q.push(set(0..4), t0);
        q.push(set(10..14), t0);
        let t = q.take(t0);
        assert_eq!(
            ids(&t.batch),
            vec![0, 1, 2, 3],
            "the second car waits for the next batch"
        );
        assert_eq!(q.len(), 4);
        let t = q.take(t0);
        assert_eq!(ids(&t.batch), vec![10, 11, 12, 13]);
    }

    #[test]
    fn a_set_larger_than_a_batch_fills_whole_batches() {
        let t0 = Instant::now();
        let mut q = BatchQueue::new(3, 5 * MS);
        q.push(set(0..8), t0);
        q.push(set(20..21), t0);
        assert_eq!(ids(&q.take(t0).batch), vec![0, 1, 2]);
        assert_eq!(ids(&q.take(t0).batch), vec![3, 4, 5]);
        assert_eq!(
            ids(&q.take(t0).batch),
            vec![6, 7, 20],
            "the tail shares a batch"
        );
        assert!(q.is_empty());
    }

    #[test]
    fn tiled_frames_count_each_model_input() {
        let t0 = Instant::now();
        let mut q = BatchQueue::new(8, 5 * MS);
        // Two cameras of 3 inputs (2x1 tiles) and a plain frame: 7 inputs, not ready.
        q.push(tiled(0..2, 3), t0);
        q.push(set(10..11), t0);
        assert_eq!(q.len(), 7);
        assert!(!q.ready(t0));
        // A four-camera set of 5 inputs each (2x2) is 20: it fills whole batches of its own,
        // each of as many frames as fit (at most 8 inputs).
        q.push(tiled(20..24, 5), t0);
        assert!(q.ready(t0));
        assert_eq!(ids(&q.take(t0).batch), vec![0, 1, 10]);
        assert_eq!(ids(&q.take(t0).batch), vec![20]);
        assert_eq!(q.len(), 15);
        assert_eq!(ids(&q.take(t0).batch), vec![21]);
        // A frame of more inputs than a batch still runs, alone.
        q.push(tiled(30..31, 10), t0);
        assert_eq!(ids(&q.take(t0).batch), vec![22]);
        assert_eq!(ids(&q.take(t0).batch), vec![23]);
        assert_eq!(ids(&q.take(t0).batch), vec![30]);
        assert!(q.is_empty() && q.due().is_none());
        // Shares split by inputs: 2 idle workers, 4 frames of 3 → at most 6 inputs each.
        q.push(tiled(40..44, 3), t0);
        assert_eq!(ids(&q.take_share(t0, 2).batch), vec![40, 41]);
        assert_eq!(ids(&q.take_share(t0, 1).batch), vec![42, 43]);
        assert!(q.is_empty());
    }

    #[test]
    fn gone_and_expired_frames_are_removed_not_run() {
        let t0 = Instant::now();
        let mut q = BatchQueue::new(4, 5 * MS);
        let a = set(0..2);
        a[0].gone.store(true, Ordering::Relaxed);
        a[1].gone.store(true, Ordering::Relaxed);
        q.push(a, t0);
        let mut b = set(10..12);
        for f in &mut b {
            f.deadline = Some(t0 + 2 * MS);
        }
        q.push(b, t0);
        q.push(set(20..22), t0);
        let t = q.take(t0 + 3 * MS);
        assert_eq!(t.cancelled, 2);
        assert_eq!(ids(&t.expired), vec![10, 11]);
        assert_eq!(ids(&t.batch), vec![20, 21]);
        assert!(q.is_empty());
    }

    #[test]
    fn with_no_delay_a_batch_is_ready_as_soon_as_frames_wait() {
        let t0 = Instant::now();
        let mut q = BatchQueue::new(8, Duration::ZERO);
        assert!(!q.ready(t0), "nothing queued");
        q.push(set(0..2), t0);
        assert!(q.ready(t0), "two frames of eight, no wait");
        assert_eq!(ids(&q.take(t0).batch), vec![0, 1]);
    }

    #[tokio::test(start_paused = true)]
    async fn an_idle_worker_takes_work_at_once_and_a_busy_one_lets_it_gather() {
        let t0 = Instant::now();
        let (tx, idle, rec, actor) = actor(1, 8, Duration::ZERO);
        let (batches, at) = (rec.batches, rec.at);
        tx.send(set(0..4)).await.unwrap();
        tokio::time::sleep(Duration::from_micros(1)).await;
        {
            let b = batches.lock().unwrap();
            assert_eq!(b.len(), 1, "the idle worker took the set");
            assert_eq!(b[0], vec![0, 1, 2, 3]);
            assert_eq!(
                at.lock().unwrap()[0],
                t0,
                "no time passed: nothing waited for a fuller batch"
            );
        }
        // The worker is busy: three sets arrive and wait for it together.
        for i in 1..4 {
            tx.send(set(i * 10..i * 10 + 2)).await.unwrap();
        }
        tokio::time::sleep(5 * MS).await;
        assert_eq!(
            batches.lock().unwrap().len(),
            1,
            "no worker is idle: frames wait"
        );
        idle.add_permits(1);
        tokio::time::sleep(Duration::from_micros(1)).await;
        assert_eq!(
            batches.lock().unwrap()[1],
            vec![10, 11, 20, 21, 30, 31],
            "what gathered while the worker was busy leaves as one batch"
        );
        drop(tx);
        idle.add_permits(1);
        actor.await.unwrap();
    }

    #[test]
    fn idle_workers_share_what_waits() {
        let t0 = Instant::now();
        let mut q = BatchQueue::new(8, Duration::ZERO);
        q.push(set(0..4), t0);
        assert_eq!(
            ids(&q.take_share(t0, 2).batch),
            vec![0, 1],
            "half for the first"
        );
        assert_eq!(
            ids(&q.take_share(t0, 1).batch),
            vec![2, 3],
            "the rest for the second"
        );
        q.push(set(10..14), t0);
        q.push(set(20..24), t0);
        assert_eq!(
            ids(&q.take_share(t0, 2).batch),
            vec![10, 11, 12, 13],
            "whole sets when they share evenly"
        );
        assert_eq!(ids(&q.take_share(t0, 1).batch), vec![20, 21, 22, 23]);
        q.push(set(30..33), t0);
        assert_eq!(
            ids(&q.take_share(t0, 1).batch),
            vec![30, 31, 32],
            "one idle worker takes all"
        );
    }

    #[tokio::test(start_paused = true)]
    async fn two_idle_workers_run_one_set_side_by_side() {
        let (tx, idle, rec, actor) = actor(2, 8, Duration::ZERO);
        let batches = rec.batches;
        tx.send(set(0..4)).await.unwrap();
        tokio::time::sleep(Duration::from_micros(1)).await;
        assert_eq!(*batches.lock().unwrap(), vec![vec![0, 1], vec![2, 3]]);
        assert_eq!(idle.available_permits(), 0, "both workers took a share");
        drop(tx);
        idle.add_permits(2);
        actor.await.unwrap();
    }

    #[tokio::test(start_paused = true)]
    async fn the_actor_batches_while_the_worker_is_busy() {
        let (tx, idle, rec, actor) = actor(1, 4, 10 * MS);
        let batches = rec.batches;
        tx.send(set(0..1)).await.unwrap();
        tokio::time::sleep(11 * MS).await;
        // Due after 10 ms with one frame: it ran alone, and the worker is now busy.
        assert_eq!(*batches.lock().unwrap(), vec![vec![0]]);
        for i in 1..7 {
            tx.send(set(i..i + 1)).await.unwrap();
        }
        tokio::time::sleep(50 * MS).await;
        assert_eq!(
            batches.lock().unwrap().len(),
            1,
            "no worker is idle: frames wait"
        );
        idle.add_permits(1);
        tokio::time::sleep(MS).await;
        assert_eq!(
            batches.lock().unwrap()[1],
            vec![1, 2, 3, 4],
            "a full batch leaves at once"
        );
        idle.add_permits(1);
        drop(tx);
        actor.await.unwrap();
        assert_eq!(
            batches.lock().unwrap()[2],
            vec![5, 6],
            "accepted frames run at shutdown"
        );
    }
}
