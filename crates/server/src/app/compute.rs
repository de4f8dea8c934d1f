//! The bounded pool that runs a request's CPU-bound work (PNG decoding, point-cloud parsing,
//! BEV rotation, the encoder, search, refinement) on blocking threads, never on the async
//! runtime's workers, so `/livez` and every other request keep being served while it runs.
//!
//! At most `workers` jobs run at once and at most `queue` more wait; a job beyond that is
//! refused at once with 503 `overloaded` (and `Retry-After`), so an overloaded service sheds
//! load instead of queueing without bound. A job holds its place until its closure returns, even
//! when the request that asked for it has timed out, so the bound counts real work.

use super::AppError;
use prometheus::{IntCounter, IntGauge};
use std::sync::Arc;
use tokio::sync::Semaphore;

#[derive(Clone)]
pub struct ComputePool {
    /// One permit per worker thread.
    workers: Arc<Semaphore>,
    /// One permit per running or waiting job: `workers + queue`.
    admitted: Arc<Semaphore>,
    queue_depth: IntGauge,
    shed: IntCounter,
    worker_count: usize,
    queue_capacity: usize,
}

/// Decrements the queue-depth gauge when a waiting job starts or is abandoned.
struct Waiting(IntGauge);

impl Drop for Waiting {
    fn drop(&mut self) {
        self.0.dec();
    }
}

impl ComputePool {
    /// `workers = 0` means one per CPU core.
    pub fn new(workers: usize, queue: usize, queue_depth: IntGauge, shed: IntCounter) -> Self {
        let worker_count = if workers == 0 {
            std::thread::available_parallelism().map(|n| n.get()).unwrap_or(2)
        } else {
            workers
        };
        Self {
            workers: Arc::new(Semaphore::new(worker_count)),
            admitted: Arc::new(Semaphore::new(worker_count + queue)),
            queue_depth,
            shed,
            worker_count,
            queue_capacity: queue,
        }
    }

    pub fn worker_count(&self) -> usize {
        self.worker_count
    }

    pub fn queue_capacity(&self) -> usize {
        self.queue_capacity
    }

    /// Runs `job` on a blocking thread once a worker is free; 503 `overloaded` when the queue
    /// is full.
    pub async fn run<T, F>(&self, job: F) -> Result<T, AppError>
    where
        T: Send + 'static,
        F: FnOnce() -> T + Send + 'static,
    {
        let Ok(admitted) = self.admitted.clone().try_acquire_owned() else {
            self.shed.inc();
            return Err(AppError::overloaded());
        };
        self.queue_depth.inc();
        let waiting = Waiting(self.queue_depth.clone());
        let worker = self
            .workers
            .clone()
            .acquire_owned()
            .await
            .map_err(|_| AppError::internal("the compute pool is closed"))?;
        drop(waiting);
        tokio::task::spawn_blocking(move || {
            let _places = (admitted, worker);
            job()
        })
        .await
        .map_err(|e| {
            if e.is_panic() {
                tracing::error!(error = %e, "a compute job panicked");
            }
            AppError::internal(format!("a compute job failed: {e}"))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    fn pool(workers: usize, queue: usize) -> ComputePool {
        let gauge = IntGauge::new("q", "q").unwrap();
        let shed = IntCounter::new("s", "s").unwrap();
        ComputePool::new(workers, queue, gauge, shed)
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn sheds_beyond_workers_plus_queue_and_recovers() {
        let p = Arc::new(pool(1, 1));
        let (tx, rx) = std::sync::mpsc::channel::<()>();
        let rx = Arc::new(std::sync::Mutex::new(rx));
        let block = |rx: Arc<std::sync::Mutex<std::sync::mpsc::Receiver<()>>>| {
            move || {
                let _ = rx.lock().map(|r| r.recv_timeout(Duration::from_secs(10)));
                7
            }
        };
        let running = tokio::spawn({
            let p = p.clone();
            let job = block(rx.clone());
            async move { p.run(job).await }
        });
        tokio::time::sleep(Duration::from_millis(50)).await;
        let waiting = tokio::spawn({
            let p = p.clone();
            let job = block(rx.clone());
            async move { p.run(job).await }
        });
        tokio::time::sleep(Duration::from_millis(50)).await;
        assert_eq!(p.queue_depth.get(), 1);
        let refused = p.run(|| 1).await.unwrap_err();
        assert_eq!(refused.code, "overloaded");
        assert_eq!(p.shed.get(), 1);
        tx.send(()).unwrap();
        tx.send(()).unwrap();
        assert_eq!(running.await.unwrap().unwrap(), 7);
        assert_eq!(waiting.await.unwrap().unwrap(), 7);
        assert_eq!(p.queue_depth.get(), 0);
        assert_eq!(p.run(|| 3).await.unwrap(), 3);
    }

    #[tokio::test]
    async fn a_panicking_job_is_an_internal_error() {
        let p = pool(1, 0);
        let e = p.run(|| -> u8 { panic!("boom") }).await.unwrap_err();
        assert_eq!(e.code, "internal");
        assert_eq!(p.run(|| 2).await.unwrap(), 2);
    }
}
