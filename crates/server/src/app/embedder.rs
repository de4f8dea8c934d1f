//! One encoder worker that embeds the BEVs of concurrent requests together.
//!
//! Requests put their images on a bounded queue and await a oneshot answer. The worker takes
//! the first job, then whatever else is queued or arrives within `encoder.max_wait_us` (0 by
//! default: no wait) until the batch holds `encoder.batch_size` images, and runs them through
//! the encoder in one call. Under load the
//! encoder then sees batches of many vehicles' BEVs instead of one BEV per call, and the
//! requests no longer queue on the encoder's lock from blocking threads. A descriptor does not
//! depend on the batch it is computed in (`tests/core/model_parity.rs` checks it bit for bit),
//! so batching changes no answer. A full queue answers 503 `overloaded`.

use super::AppError;
use l2rsi_core::bev::SemanticImage;
use l2rsi_core::encoder::{Encoder, EncoderError};
use std::sync::mpsc::{sync_channel, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Descriptors of one job, row-major `[images × dim]`, and the encoder's wall time per image
/// of the batch they were computed in (ms).
pub struct Embedded {
    pub descriptors: Vec<f32>,
    pub embed_ms: f64,
}

struct Job {
    images: Vec<SemanticImage>,
    count: usize,
    reply: tokio::sync::oneshot::Sender<Result<Embedded, AppError>>,
}

/// The handle requests use; the worker thread stops when the last handle is dropped.
pub struct Embedder {
    jobs: SyncSender<Job>,
    dim: usize,
    input_px: usize,
}

impl Embedder {
    /// Starts the worker: batches of up to `max_batch` images, gathered for at most `max_wait`,
    /// with `queue` jobs allowed to wait.
    pub fn start(
        encoder: Arc<Encoder>,
        max_batch: usize,
        max_wait: Duration,
        queue: usize,
    ) -> std::io::Result<Self> {
        let (jobs, rx) = sync_channel(queue.max(1));
        let (dim, input_px) = (encoder.dim(), encoder.input_px());
        std::thread::Builder::new()
            .name("l2rsi-encoder".into())
            .spawn(move || run_worker(&encoder, &rx, max_batch.max(1), max_wait))?;
        Ok(Self { jobs, dim, input_px })
    }

    /// Embeds `images` (each `input_px` square) with whatever other requests are waiting.
    pub async fn embed(&self, images: Vec<SemanticImage>) -> Result<Embedded, AppError> {
        // A wrong size is this request's fault: refuse it here, never inside a shared batch.
        if let Some(img) = images.iter().find(|i| i.width != self.input_px || i.height != self.input_px) {
            return Err(
                EncoderError::InputSize { got: img.width.max(img.height), expected: self.input_px }.into()
            );
        }
        if images.is_empty() {
            return Ok(Embedded { descriptors: Vec::new(), embed_ms: 0.0 });
        }
        let (reply, answer) = tokio::sync::oneshot::channel();
        let count = images.len();
        match self.jobs.try_send(Job { images, count, reply }) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) => return Err(AppError::overloaded()),
            Err(TrySendError::Disconnected(_)) => {
                return Err(AppError::internal("the encoder worker has stopped"))
            }
        }
        answer.await.map_err(|_| AppError::internal("the encoder worker has stopped"))?
    }

    /// Descriptor length `D`.
    pub fn dim(&self) -> usize {
        self.dim
    }
}

fn run_worker(encoder: &Encoder, rx: &Receiver<Job>, max_batch: usize, max_wait: Duration) {
    while let Ok(first) = rx.recv() {
        let mut n = first.count;
        let mut jobs = vec![first];
        let deadline = Instant::now() + max_wait;
        while n < max_batch {
            match rx.recv_timeout(deadline.saturating_duration_since(Instant::now())) {
                Ok(job) => {
                    n += job.count;
                    jobs.push(job);
                }
                Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => break,
            }
        }
        let images: Vec<SemanticImage> =
            jobs.iter_mut().flat_map(|j| std::mem::take(&mut j.images)).collect();
        let t = Instant::now();
        let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| encoder.embed(&images)));
        let embed_ms = t.elapsed().as_secs_f64() * 1e3 / images.len().max(1) as f64;
        match result {
            Ok(Ok(all)) => {
                let dim = encoder.dim();
                let mut rows = all.chunks_exact(dim);
                for job in jobs {
                    let descriptors: Vec<f32> = rows.by_ref().take(job.count).flatten().copied().collect();
                    // The receiver is gone only if its request was abandoned.
                    let _ = job.reply.send(Ok(Embedded { descriptors, embed_ms }));
                }
            }
            Ok(Err(e)) => {
                let message = e.to_string();
                for job in jobs {
                    let _ = job.reply.send(Err(EncoderError::Run(message.clone()).into()));
                }
            }
            Err(_) => {
                tracing::error!("the encoder panicked");
                for job in jobs {
                    let _ = job.reply.send(Err(AppError::internal("the encoder failed")));
                }
            }
        }
    }
}
