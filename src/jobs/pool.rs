//! A bounded CPU worker pool with two priorities. Interactive tasks (single
//! synchronous runs) are always taken before batch tasks (job runs), so a
//! large sweep delays a small request by at most the runs already executing.
//! Both queues have a capacity; a full queue refuses new work instead of
//! dropping accepted work.

use std::collections::VecDeque;
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// A unit of work.
pub type Task = Box<dyn FnOnce() + Send + 'static>;

/// Which queue a task goes to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Priority {
    /// Taken first.
    Interactive,
    /// Taken when no interactive task waits.
    Batch,
}

/// The queue for this priority is full.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct QueueFull;

#[derive(Default)]
struct Queues {
    interactive: VecDeque<Task>,
    batch: VecDeque<Task>,
    running: usize,
    stopping: bool,
}

struct Shared {
    queues: Mutex<Queues>,
    work: Condvar,
    idle: Condvar,
    interactive_capacity: usize,
    batch_capacity: usize,
}

/// The pool. Dropping it lets queued work finish, then joins the workers.
pub struct Pool {
    shared: Arc<Shared>,
    workers: Mutex<Vec<JoinHandle<()>>>,
    size: usize,
}

impl Pool {
    /// `workers` threads; queues hold at most the given numbers of waiting tasks.
    pub fn new(workers: usize, interactive_capacity: usize, batch_capacity: usize) -> Self {
        let shared = Arc::new(Shared {
            queues: Mutex::new(Queues::default()),
            work: Condvar::new(),
            idle: Condvar::new(),
            interactive_capacity,
            batch_capacity,
        });
        let size = workers.max(1);
        let handles = (0..size)
            .map(|i| {
                let shared = Arc::clone(&shared);
                std::thread::Builder::new()
                    .name(format!("torquelab-worker-{i}"))
                    .spawn(move || worker(&shared))
                    .expect("spawning a worker thread")
            })
            .collect();
        Self { shared, workers: Mutex::new(handles), size }
    }

    /// Number of worker threads.
    pub fn size(&self) -> usize {
        self.size
    }

    /// Queues one task, or refuses it when its queue is full or the pool is stopping.
    pub fn submit(&self, priority: Priority, task: Task) -> Result<(), QueueFull> {
        self.submit_all(priority, vec![task])
    }

    /// Queues every task or none of them.
    pub fn submit_all(&self, priority: Priority, tasks: Vec<Task>) -> Result<(), QueueFull> {
        self.enqueue(priority, tasks, true)
    }

    /// Queues work accepted before a restart, whatever the queue's capacity:
    /// nothing accepted is ever dropped.
    pub fn resubmit(&self, priority: Priority, tasks: Vec<Task>) {
        let _ = self.enqueue(priority, tasks, false);
    }

    fn enqueue(&self, priority: Priority, tasks: Vec<Task>, bounded: bool) -> Result<(), QueueFull> {
        let mut q = self.shared.queues.lock().expect("pool lock");
        if q.stopping {
            return Err(QueueFull);
        }
        let (queue, capacity) = match priority {
            Priority::Interactive => (&mut q.interactive, self.shared.interactive_capacity),
            Priority::Batch => (&mut q.batch, self.shared.batch_capacity),
        };
        if bounded && queue.len() + tasks.len() > capacity {
            return Err(QueueFull);
        }
        queue.extend(tasks);
        drop(q);
        self.shared.work.notify_all();
        Ok(())
    }

    /// (interactive waiting, batch waiting, running).
    pub fn load(&self) -> (usize, usize, usize) {
        let q = self.shared.queues.lock().expect("pool lock");
        (q.interactive.len(), q.batch.len(), q.running)
    }

    /// Waits until nothing is queued or running, at most `timeout`. True when idle.
    pub fn wait_idle(&self, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        let mut q = self.shared.queues.lock().expect("pool lock");
        loop {
            if q.running == 0 && q.interactive.is_empty() && q.batch.is_empty() {
                return true;
            }
            let now = Instant::now();
            if now >= deadline {
                return false;
            }
            q = self.shared.idle.wait_timeout(q, deadline - now).expect("pool lock").0;
        }
    }
}

impl Drop for Pool {
    fn drop(&mut self) {
        self.shared.queues.lock().expect("pool lock").stopping = true;
        self.shared.work.notify_all();
        for h in self.workers.lock().expect("pool lock").drain(..) {
            let _ = h.join();
        }
    }
}

fn worker(shared: &Shared) {
    loop {
        let task = {
            let mut q = shared.queues.lock().expect("pool lock");
            loop {
                if let Some(t) = q.interactive.pop_front().or_else(|| q.batch.pop_front()) {
                    q.running += 1;
                    break t;
                }
                if q.stopping {
                    return;
                }
                q = shared.work.wait(q).expect("pool lock");
            }
        };
        // A panicking task must not take the worker down; the task itself reports failure.
        let _ = std::panic::catch_unwind(std::panic::AssertUnwindSafe(task));
        let mut q = shared.queues.lock().expect("pool lock");
        q.running -= 1;
        drop(q);
        shared.idle.notify_all();
    }
}
