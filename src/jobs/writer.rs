//! The store's writer thread. Simulation threads encode a finished run and
//! hand it over; the writer writes whatever has arrived in one transaction
//! (group commit), then makes those runs visible: a run a client can see is
//! always in the store. The simulation threads never wait for the disk.

use std::sync::mpsc::{self, Receiver, Sender};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::Instant;

use super::{Finished, Job, Slot, complete};
use crate::store::{FinishedRun, Store};

/// Most runs written in one transaction.
const MAX_GROUP: usize = 256;

/// A finished run on its way to the store.
pub(super) struct Write {
    pub job: Arc<Job>,
    pub index: usize,
    pub slot: Slot,
    pub record: Finished,
}

#[derive(Default)]
struct Pending {
    count: Mutex<usize>,
    idle: Condvar,
}

impl Pending {
    fn done(&self, n: usize) {
        *self.count.lock().expect("writer lock") -= n;
        self.idle.notify_all();
    }
}

/// The writer thread and its queue. Dropping it writes what is queued, then joins the thread.
pub(super) struct Writer {
    queue: Mutex<Option<Sender<Write>>>,
    pending: Arc<Pending>,
    thread: Mutex<Option<JoinHandle<()>>>,
}

impl Writer {
    /// Starts the thread writing to `store`.
    pub fn new(store: Arc<Store>) -> Self {
        let (tx, rx) = mpsc::channel();
        let pending = Arc::new(Pending::default());
        let counter = Arc::clone(&pending);
        let thread = std::thread::Builder::new()
            .name("torquelab-writer".into())
            .spawn(move || write_all(&store, &rx, &counter))
            .expect("spawning the writer thread");
        Self { queue: Mutex::new(Some(tx)), pending, thread: Mutex::new(Some(thread)) }
    }

    /// Queues a finished run for writing.
    pub fn send(&self, write: Write) {
        *self.pending.count.lock().expect("writer lock") += 1;
        let queue = self.queue.lock().expect("writer lock");
        let unsent = match queue.as_ref() {
            Some(q) => q.send(write).err().map(|e| e.0),
            None => Some(write),
        };
        drop(queue);
        if let Some(write) = unsent {
            // The thread is gone (only after shutdown): keep the result in memory.
            complete(&write.job, write.index, write.slot, false);
            self.pending.done(1);
        }
    }

    /// Waits until everything queued is written, at most until `deadline`. True when it is.
    pub fn wait_idle(&self, deadline: Instant) -> bool {
        let mut count = self.pending.count.lock().expect("writer lock");
        while *count > 0 {
            let now = Instant::now();
            if now >= deadline {
                return false;
            }
            count = self.pending.idle.wait_timeout(count, deadline - now).expect("writer lock").0;
        }
        true
    }
}

impl Drop for Writer {
    fn drop(&mut self) {
        self.queue.lock().expect("writer lock").take();
        if let Some(thread) = self.thread.lock().expect("writer lock").take() {
            let _ = thread.join();
        }
    }
}

fn write_all(store: &Store, queue: &Receiver<Write>, pending: &Pending) {
    while let Ok(first) = queue.recv() {
        let mut group = vec![first];
        while group.len() < MAX_GROUP {
            match queue.try_recv() {
                Ok(write) => group.push(write),
                Err(_) => break,
            }
        }
        let ids: Vec<String> = group.iter().map(|w| w.job.id.to_string()).collect();
        let rows: Vec<FinishedRun<'_>> = group
            .iter()
            .zip(&ids)
            .map(|(w, id)| FinishedRun {
                job: id,
                index: w.index,
                state: w.record.state.as_str(),
                message: Some(&w.record.message),
                metrics: w.record.metrics.as_deref(),
                result: w.record.result.as_deref(),
            })
            .collect();
        let stored = match store.finish_runs(&rows) {
            Ok(()) => true,
            Err(e) => {
                // Keep the results in memory: clients can still read them from this process.
                tracing::error!("writing {} finished runs: {e}", rows.len());
                false
            }
        };
        drop(rows);
        let n = group.len();
        for write in group {
            complete(&write.job, write.index, write.slot, stored);
        }
        pending.done(n);
    }
}
