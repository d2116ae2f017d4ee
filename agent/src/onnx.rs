//! ONNX models through ONNX Runtime (`ort`, loaded at run time).
//!
//! The runtime library is not linked: it is loaded once per process from
//! `$MURMUR_ORT_DYLIB`, else from `$MURMUR_CACHE/onnxruntime/` (default
//! `~/.cache/murmur/onnxruntime/`, where `scripts/setup_ort.sh` puts the library of PyPI's
//! `onnxruntime` 1.31.1 wheel). Every model is checked against the contract its policy expects
//! when it is loaded, so a wrong file fails at start with what was expected and what was found,
//! not at the first tick.

use ort::environment::Environment;
use ort::session::Session;
use ort::value::{Outlet, TensorElementType, ValueType};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// The ONNX Runtime version the models were verified with.
pub const ORT_VERSION: &str = "1.31.1";

#[derive(Debug, thiserror::Error)]
pub enum OnnxError {
    #[error(
        "ONNX Runtime library not usable at {path}: {detail} (run scripts/setup_ort.sh, or set MURMUR_ORT_DYLIB)"
    )]
    Runtime { path: String, detail: String },
    #[error("model {path}: {detail}")]
    Model { path: String, detail: String },
    #[error("model {path}: {detail}")]
    Contract { path: String, detail: String },
    #[error("inference: {0}")]
    Run(String),
}

/// Where the runtime library is looked for.
pub fn runtime_path() -> PathBuf {
    if let Some(p) = std::env::var_os("MURMUR_ORT_DYLIB") {
        return PathBuf::from(p);
    }
    let cache = std::env::var_os("MURMUR_CACHE")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            let home = std::env::var_os("HOME")
                .map(PathBuf::from)
                .unwrap_or_else(|| PathBuf::from("/tmp"));
            home.join(".cache").join("murmur")
        });
    cache
        .join("onnxruntime")
        .join(format!("libonnxruntime.so.{ORT_VERSION}"))
}

/// The process's one ONNX Runtime environment (ort allows only one).
pub fn environment() -> Result<&'static Environment, OnnxError> {
    static ENV: OnceLock<Result<Environment, String>> = OnceLock::new();
    let path = runtime_path();
    let env = ENV.get_or_init(|| {
        if !path.exists() {
            return Err("file not found".to_string());
        }
        ort::init_from(&path)
            .map_err(|e| format!("{e:?}"))?
            .with_name("murmur")
            .with_telemetry(false)
            .build()
            .map_err(|e| format!("{e}"))
    });
    env.as_ref().map_err(|e| OnnxError::Runtime {
        path: path.display().to_string(),
        detail: e.clone(),
    })
}

/// One input or output a policy expects: name, f32, shape with −1 for dynamic axes.
#[derive(Debug, Clone, Copy)]
pub struct Port<'a> {
    pub name: &'a str,
    pub shape: &'a [i64],
}

/// Opens `path` with one intra-op and one inter-op thread (one agent, one core share) and
/// checks its inputs and outputs against `inputs` / `outputs`.
pub fn load(path: &Path, inputs: &[Port], outputs: &[Port]) -> Result<Session, OnnxError> {
    let session = open(path)?;
    check_contract(path, &session, inputs, outputs)?;
    Ok(session)
}

/// Opens `path` without checking its ports, for models whose expected shapes depend on their
/// own metadata (read it with [`metadata`], then call [`check_contract`]).
pub fn open(path: &Path) -> Result<Session, OnnxError> {
    let env = environment()?;
    let shown = path.display().to_string();
    if !path.exists() {
        return Err(OnnxError::Model {
            path: shown,
            detail: "file not found".into(),
        });
    }
    build(env, path).map_err(|e| OnnxError::Model {
        path: shown,
        detail: e.to_string(),
    })
}

/// Checks the session's inputs and outputs (names in order, f32, shapes) against the contract.
pub fn check_contract(
    path: &Path,
    session: &Session,
    inputs: &[Port],
    outputs: &[Port],
) -> Result<(), OnnxError> {
    let contract = |detail| OnnxError::Contract {
        path: path.display().to_string(),
        detail,
    };
    check_ports("input", session.inputs(), inputs).map_err(contract)?;
    check_ports("output", session.outputs(), outputs).map_err(contract)
}

/// The model's custom metadata property `key` (ONNX `metadata_props`), `None` if absent.
pub fn metadata(session: &Session, key: &str) -> Option<String> {
    session.metadata().ok()?.custom(key)
}

fn build(env: &Environment, path: &Path) -> ort::Result<Session> {
    Session::builder(env)?
        .with_intra_threads(1)?
        .with_inter_threads(1)?
        .with_parallel_execution(false)?
        .commit_from_file(path)
}

fn check_ports(kind: &str, got: &[Outlet], want: &[Port]) -> Result<(), String> {
    let names: Vec<&str> = got.iter().map(|o| o.name()).collect();
    let want_names: Vec<&str> = want.iter().map(|p| p.name).collect();
    if names != want_names {
        return Err(format!("{kind}s are {names:?}, expected {want_names:?}"));
    }
    for (o, p) in got.iter().zip(want) {
        match o.dtype() {
            ValueType::Tensor { ty, shape, .. } => {
                if *ty != TensorElementType::Float32 || shape[..] != p.shape[..] {
                    return Err(format!(
                        "{kind} `{}` is {ty:?}{:?}, expected Float32{:?}",
                        p.name,
                        &shape[..],
                        p.shape
                    ));
                }
            }
            other => return Err(format!("{kind} `{}` is not a tensor: {other:?}", p.name)),
        }
    }
    Ok(())
}
