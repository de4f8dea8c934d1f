//! The ONNX encoder (SPEC §4): one model for both views, input `float32 [N, 5, H, W]` one-hot,
//! output `float32 [N, D]`, L2-normalised here whatever the model does.
//!
//! ONNX Runtime is loaded dynamically from a path given in the configuration (the PyPI wheel's
//! `libonnxruntime.so.1.31.1`), once per process.

use crate::bev::SemanticImage;
use crate::semantics::{classes_metadata, NUM_CLASSES};
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

/// Why the encoder could not be loaded or run.
#[derive(Debug, thiserror::Error)]
pub enum EncoderError {
    /// No ONNX Runtime library at the configured path.
    #[error(
        "ONNX Runtime library not found at {0} (set onnxruntime.dylib_path / L2RSI_ONNXRUNTIME__DYLIB_PATH; \
         `scripts/setup.sh` installs it into .deps/)"
    )]
    RuntimeMissing(PathBuf),
    /// The ONNX Runtime library would not load or initialise.
    #[error("cannot load ONNX Runtime: {0}")]
    RuntimeLoad(String),
    /// ONNX Runtime is already loaded from another path (the one given).
    #[error("ONNX Runtime was already initialised from {0}; one library per process")]
    RuntimeMismatch(PathBuf),
    /// The model file cannot be read or is not a loadable ONNX model.
    #[error("model file {path}: {reason}")]
    ModelFile {
        /// The model file.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
    /// The model's metadata, inputs or outputs break the encoder contract (contracts §4).
    #[error("model {path} does not meet the encoder contract: {reason}")]
    Contract {
        /// The model file.
        path: PathBuf,
        /// Which rule it breaks.
        reason: String,
    },
    /// Inference failed or returned an unexpected shape.
    #[error("encoder run failed: {0}")]
    Run(String),
    /// An input image is not `input_px × input_px`.
    #[error("input image is {got}×{got} px but the model takes {expected}×{expected}")]
    InputSize {
        /// The image's larger side, pixels.
        got: usize,
        /// The model's `input_px`.
        expected: usize,
    },
}

static RUNTIME: OnceLock<Result<(PathBuf, ort::environment::Environment), String>> = OnceLock::new();

/// Loads ONNX Runtime from `dylib` once per process and returns its environment.
pub fn init_runtime(dylib: &Path) -> Result<&'static ort::environment::Environment, EncoderError> {
    if !dylib.is_file() {
        return Err(EncoderError::RuntimeMissing(dylib.to_path_buf()));
    }
    let entry = RUNTIME.get_or_init(|| {
        let builder = ort::init_from(dylib).map_err(|e| e.to_string())?;
        let env = builder.with_name("l2rsi").build().map_err(|e| e.to_string())?;
        Ok((dylib.to_path_buf(), env))
    });
    match entry {
        Ok((path, env)) => {
            if path != dylib && path.canonicalize().ok() != dylib.canonicalize().ok() {
                return Err(EncoderError::RuntimeMismatch(path.clone()));
            }
            Ok(env)
        }
        Err(e) => Err(EncoderError::RuntimeLoad(e.clone())),
    }
}

/// What a model declares about itself (ONNX `metadata_props`) plus its identity.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ModelInfo {
    /// `l2rsi.name` from the metadata, else the file stem.
    pub name: String,
    /// The model file it was loaded from.
    pub path: PathBuf,
    /// SHA-256 of the model file: a map's descriptors belong to exactly this model.
    pub sha256: String,
    /// Side of the square input image, pixels (`l2rsi.input_px`).
    pub input_px: usize,
    /// Side of the submap the input covers, metres (`l2rsi.submap_m`).
    pub submap_m: f64,
    /// Length `D` of a descriptor (`l2rsi.descriptor_dim`).
    pub descriptor_dim: usize,
}

/// Settings for loading an encoder.
#[derive(Debug, Clone)]
pub struct EncoderOptions {
    /// The ONNX model file.
    pub model: PathBuf,
    /// The ONNX Runtime shared library (loaded once per process).
    pub dylib: PathBuf,
    /// Intra-op threads of the session (at least 1).
    pub threads: usize,
    /// Images per inference run (at least 1).
    pub batch_size: usize,
    /// Let ONNX Runtime's intra-op threads spin while they wait for work. Off in a server: the
    /// spinning costs CPU between requests (TOOLCHAIN: 3.4 vs 1.2 ms of CPU per BEV with two
    /// threads, calls 2 ms apart) for little wall time.
    pub spin_wait: bool,
}

thread_local! {
    /// The one-hot input of this thread's last batch, reused by the next: 10 MB for 32 BEVs of
    /// 128 px, which the allocator otherwise returns to the kernel and takes back fresh (zeroed
    /// page by page) on every call. The service embeds on one worker thread.
    static INPUT: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// The largest input buffer a thread keeps between calls (floats; 64 MiB, 200 BEVs of 128 px).
const KEPT_INPUT_FLOATS: usize = 16 << 20;

/// A loaded ONNX model checked against the encoder contract (contracts §4); shared across threads.
pub struct Encoder {
    info: ModelInfo,
    batch_size: usize,
    // `Session::run` needs `&mut`; one session shared under a lock keeps memory flat, and its
    // intra-op threads already use the cores.
    session: Mutex<ort::session::Session>,
}

impl std::fmt::Debug for Encoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Encoder").field("info", &self.info).finish()
    }
}

/// Hex SHA-256 of a file: the identity of a model (contracts §4).
pub fn sha256_file(path: &Path) -> Result<String, std::io::Error> {
    let bytes = std::fs::read(path)?;
    Ok(hex::encode(Sha256::digest(&bytes)))
}

fn parse_meta<T: std::str::FromStr>(
    meta: &ort::session::ModelMetadata<'_>,
    key: &str,
    path: &Path,
) -> Result<T, EncoderError> {
    let raw = meta.custom(key).ok_or_else(|| EncoderError::Contract {
        path: path.to_path_buf(),
        reason: format!("metadata key `{key}` is missing"),
    })?;
    raw.trim().parse().map_err(|_| EncoderError::Contract {
        path: path.to_path_buf(),
        reason: format!("metadata `{key}` = {raw:?} is not a valid value"),
    })
}

impl Encoder {
    /// Loads the model, checks its metadata against the contract and proves its output width with a dry run.
    pub fn load(opts: &EncoderOptions) -> Result<Self, EncoderError> {
        let env = init_runtime(&opts.dylib)?;
        let path = opts.model.clone();
        let file_err = |reason: String| EncoderError::ModelFile { path: path.clone(), reason };
        let sha256 = sha256_file(&path).map_err(|e| file_err(e.to_string()))?;
        let builder = ort::session::Session::builder(env).map_err(|e| file_err(e.to_string()))?;
        let mut builder = builder
            .with_intra_threads(opts.threads.max(1))
            .map_err(|e| file_err(e.to_string()))?
            .with_inter_threads(1)
            .map_err(|e| file_err(e.to_string()))?
            .with_intra_op_spinning(opts.spin_wait)
            .map_err(|e| file_err(e.to_string()))?;
        let session = builder.commit_from_file(&path).map_err(|e| file_err(e.to_string()))?;
        let contract = |reason: String| EncoderError::Contract { path: path.clone(), reason };

        let (name, input_px, submap_m, descriptor_dim) = {
            let meta = session.metadata().map_err(|e| file_err(e.to_string()))?;
            let classes: String = parse_meta(&meta, "l2rsi.classes", &path)?;
            if classes.replace(' ', "") != classes_metadata() {
                return Err(contract(format!(
                    "l2rsi.classes is {classes:?}, the service uses {:?}",
                    classes_metadata()
                )));
            }
            let encoding: String = parse_meta(&meta, "l2rsi.input_encoding", &path)?;
            if encoding != "onehot" {
                return Err(contract(format!("l2rsi.input_encoding is {encoding:?}, expected \"onehot\"")));
            }
            let input_px: usize = parse_meta(&meta, "l2rsi.input_px", &path)?;
            let submap_m: f64 = parse_meta(&meta, "l2rsi.submap_m", &path)?;
            let descriptor_dim: usize = parse_meta(&meta, "l2rsi.descriptor_dim", &path)?;
            if !((8..=2048).contains(&input_px) && submap_m.is_finite() && submap_m > 0.0)
                || descriptor_dim == 0
            {
                return Err(contract(format!(
                    "implausible metadata: input_px {input_px}, submap_m {submap_m}, descriptor_dim {descriptor_dim}"
                )));
            }
            let name = meta
                .custom("l2rsi.name")
                .or_else(|| path.file_stem().map(|s| s.to_string_lossy().into_owned()))
                .unwrap_or_else(|| "model".into());
            (name, input_px, submap_m, descriptor_dim)
        };
        if session.inputs().len() != 1 || session.outputs().is_empty() {
            return Err(contract(format!(
                "expected one input and one output, found {} and {}",
                session.inputs().len(),
                session.outputs().len()
            )));
        }
        let encoder = Self {
            info: ModelInfo { name, path: path.clone(), sha256, input_px, submap_m, descriptor_dim },
            batch_size: opts.batch_size.max(1),
            session: Mutex::new(session),
        };
        // A dry run proves the declared shapes: a model whose output width differs is refused now,
        // not on the first query.
        let probe = encoder.embed(&[SemanticImage::empty(input_px, input_px)])?;
        if probe.len() != descriptor_dim {
            return Err(contract(format!(
                "declares descriptor_dim {descriptor_dim} but outputs {}",
                probe.len()
            )));
        }
        Ok(encoder)
    }

    /// What the model declares about itself.
    pub fn info(&self) -> &ModelInfo {
        &self.info
    }

    /// Side of the square input image, pixels.
    pub fn input_px(&self) -> usize {
        self.info.input_px
    }

    /// Descriptor length `D`.
    pub fn dim(&self) -> usize {
        self.info.descriptor_dim
    }

    /// Embeds images (each `input_px × input_px`, north-up) into L2-normalised descriptors,
    /// returned row-major `[images.len() × dim]`. Runs in batches of `batch_size`.
    pub fn embed(&self, images: &[SemanticImage]) -> Result<Vec<f32>, EncoderError> {
        let mut out = Vec::with_capacity(images.len() * self.info.descriptor_dim);
        INPUT.with_borrow_mut(|input| {
            let run = self.embed_into(images, input, &mut out);
            // Kept whether or not the call succeeded, unless it is oversized.
            if input.capacity() > KEPT_INPUT_FLOATS {
                *input = Vec::new();
            }
            run
        })?;
        Ok(out)
    }

    /// [`Self::embed`]'s batches, one-hot encoded into `input`.
    fn embed_into(
        &self,
        images: &[SemanticImage],
        input: &mut Vec<f32>,
        out: &mut Vec<f32>,
    ) -> Result<(), EncoderError> {
        let px = self.info.input_px;
        for chunk in images.chunks(self.batch_size) {
            input.clear();
            for img in chunk {
                if img.width != px || img.height != px {
                    return Err(EncoderError::InputSize { got: img.width.max(img.height), expected: px });
                }
                img.one_hot_into(input);
            }
            self.run_batch(chunk.len(), input, out)?;
        }
        Ok(())
    }

    fn run_batch(&self, n: usize, input: &[f32], out: &mut Vec<f32>) -> Result<(), EncoderError> {
        let px = self.info.input_px;
        let shape = [n as i64, NUM_CLASSES as i64, px as i64, px as i64];
        let tensor = ort::value::TensorRef::from_array_view((shape, input))
            .map_err(|e| EncoderError::Run(e.to_string()))?;
        let mut session =
            self.session.lock().map_err(|_| EncoderError::Run("encoder lock poisoned".into()))?;
        let outputs = session.run(ort::inputs![tensor]).map_err(|e| EncoderError::Run(e.to_string()))?;
        let (out_shape, data) =
            outputs[0].try_extract_tensor::<f32>().map_err(|e| EncoderError::Run(e.to_string()))?;
        let dim = self.info.descriptor_dim;
        if out_shape.len() != 2 || out_shape[0] as usize != n || out_shape[1] as usize != dim {
            return Err(EncoderError::Run(format!(
                "model returned shape {out_shape:?}, expected [{n}, {dim}]"
            )));
        }
        for row in data.chunks_exact(dim) {
            let start = out.len();
            out.extend_from_slice(row);
            normalise(&mut out[start..]);
        }
        Ok(())
    }
}

/// L2-normalises in place; a zero or non-finite vector becomes all zeros (matches nothing).
pub fn normalise(v: &mut [f32]) {
    let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    if norm.is_finite() && norm > 0.0 {
        v.iter_mut().for_each(|x| *x /= norm);
    } else {
        v.iter_mut().for_each(|x| *x = 0.0);
    }
}
