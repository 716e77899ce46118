//! Checkpoints: the whole state of a run after each finished task, written so that a crash
//! at any instant leaves the previous or the new checkpoint, never a mix, and read back
//! with every file checked.
//!
//! # Files (in `RUN/checkpoint/`)
//! - `manifest.json`: the commit record. One line of JSON,
//!   `{"format":"l2d-checkpoint","crc32":"<crc of the manifest>","manifest":{…}}`, whose
//!   manifest names the generation, the state file, every replay chunk file with its size
//!   and CRC-32, the CRC-32 of `config.json`, how much of `events.jsonl` the checkpoint
//!   covers (lines, bytes, CRC-32 of those bytes), and the CRC-32s of `summary.json` and
//!   `model.safetensors` as this generation writes them (and as the previous one did).
//! - `state-<generation>.safetensors`: everything but the replay chunks. Its metadata key
//!   `l2d.run` holds the state as JSON (counters, records, the remaining task script, the
//!   undo stack, generators, ...), with every long numeric sequence (network weights,
//!   targets, Adam moments, the never-sampled queue) taken out as a tensor named by its
//!   path, e.g. `policy.Learned.online.0.values.3` or `undo.2.policy.Learned.critic_opt.m.0`
//!   (see [`split`]).
//! - `replay/chunk-<id>.safetensors`: one copy-on-write chunk of the replay buffer (≤ 128 KB
//!   of frames, scalars, actions, rewards, flags or priorities: tensor `data`, metadata
//!   `len`, the chunk's length; trailing zero bytes are not stored). A chunk shared by the
//!   live buffer and the undo snapshots is stored once, and a chunk already on disk is not
//!   written again: each checkpoint writes only the chunks changed since the previous one.
//!   Every frame is stored once (the buffer keeps one slot per observation).
//! - `model.safetensors`: the networks (online and target) for other tools; derived from
//!   the state, rewritten after each commit.
//!
//! # Writing a generation
//! 1. New replay chunks and the state file, each written and fsynced, then their folders
//!    fsynced. They have names no committed manifest uses, so a crash here leaves files the
//!    next load removes.
//! 2. `manifest.json` replaced atomically (temporary file, fsync, rename, fsync of the
//!    folder): the commit point.
//! 3. `summary.json` and `model.safetensors` rewritten (each atomically). A crash before
//!    this leaves them one generation behind, which the manifest recognises ("previous")
//!    and a resume rewrites.
//! 4. Files no longer referenced (older state files, replay chunks nothing holds, stray
//!    temporary files) removed.
//!
//! A failure (full disk, unwritable folder) before step 2 removes what it wrote and leaves
//! the previous generation as it was.
//!
//! # Reading
//! [`load`] checks the manifest's own checksum, `config.json` against the recorded CRC,
//! the state file and every chunk (size, CRC-32, safetensors structure), `events.jsonl`
//! (it must begin with exactly the bytes the checkpoint covers; lines after them belong to
//! a task whose checkpoint was never committed and are cut off), and `summary.json` /
//! `model.safetensors` (this generation's or the previous one's, else damaged). Every
//! failure names the file and what is wrong.

pub mod split;

use std::borrow::Cow;
use std::cell::RefCell;
use std::collections::{HashMap, HashSet};
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::rc::Rc;
use std::sync::Arc;

use anyhow::{Context, Result, anyhow, bail, ensure};
use safetensors::{Dtype, SafeTensors};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::runfolder::{EventsMark, RunFolder, write_atomic};
use crate::slots::{AnyChunk, ChunkCodec, with_chunk_codec};
use split::{Tensor, elem_size};

/// The CRC-32 (IEEE, as zlib's) of `bytes`: the checksum of every checkpoint file. Check a
/// file by hand with `python3 -c "import zlib,sys; print('%08x' % zlib.crc32(open(sys.argv[1],'rb').read()))" FILE`.
pub fn crc32(bytes: &[u8]) -> u32 {
    crc32fast::hash(bytes)
}

/// A checksum as written in the manifest: eight lowercase hex digits.
pub fn hex(crc: u32) -> String {
    format!("{crc:08x}")
}

/// The manifest's file name.
pub const MANIFEST: &str = "manifest.json";
/// The folder of the replay chunks.
pub const REPLAY_DIR: &str = "replay";
/// The exported networks' file name.
pub const MODEL: &str = "model.safetensors";
const FORMAT: &str = "l2d-checkpoint";
const VERSION: u32 = 1;
const STATE_KEY: &str = "l2d.run";

/// A file the manifest refers to.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileRef {
    file: String,
    bytes: u64,
    crc32: String,
}

/// A replay chunk file (`replay/chunk-<id>.safetensors`).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ChunkRef {
    id: u64,
    bytes: u64,
    crc32: String,
}

/// A file derived from the state: its CRC as this generation writes it, and as the
/// previous generation wrote it.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct DerivedRef {
    crc32: String,
    previous_crc32: Option<String>,
}

#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct EventsRef {
    lines: u64,
    bytes: u64,
    crc32: String,
}

#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Manifest {
    version: u32,
    generation: u64,
    written_by: String,
    config_crc32: String,
    events: EventsRef,
    summary: DerivedRef,
    model: Option<DerivedRef>,
    state: FileRef,
    next_chunk: u64,
    chunks: Vec<ChunkRef>,
}

/// A chunk the last committed generation references.
struct Known {
    id: u64,
    /// Held so that the address stays this chunk's (and its contents unchanged: the
    /// buffer copies a chunk it shares before writing it).
    chunk: AnyChunk,
    bytes: u64,
    crc: u32,
}

/// Writes a run's checkpoints; remembers which replay chunks are on disk already.
pub struct Checkpointer {
    dir: PathBuf,
    generation: Option<u64>,
    next_chunk: u64,
    known: HashMap<usize, Known>,
    summary_crc: Option<u32>,
    model_crc: Option<u32>,
}

/// What a [`load`] found.
pub struct Loaded<T> {
    /// The state.
    pub state: T,
    /// The writer, continuing after the loaded generation.
    pub checkpointer: Checkpointer,
    /// The generation loaded.
    pub generation: u64,
    /// Bytes of `events.jsonl` after the checkpoint's part that were cut off.
    pub dropped_event_bytes: u64,
}

fn chunk_path(dir: &Path, id: u64) -> PathBuf {
    dir.join(REPLAY_DIR)
        .join(format!("chunk-{id:08}.safetensors"))
}

fn state_name(generation: u64) -> String {
    format!("state-{generation:06}.safetensors")
}

/// Write `bytes` to a new file, fsynced (the caller fsyncs the folder).
fn write_synced(path: &Path, bytes: &[u8]) -> Result<()> {
    (|| -> std::io::Result<()> {
        let mut f = File::create(path)?;
        f.write_all(bytes)?;
        f.sync_all()
    })()
    .with_context(|| format!("cannot write {}", path.display()))
}

fn sync_dir(dir: &Path) -> Result<()> {
    File::open(dir)
        .and_then(|d| d.sync_all())
        .with_context(|| format!("cannot sync folder {}", dir.display()))
}

/// The bytes of a chunk file: tensor `data` (trailing zero elements dropped), metadata
/// `len`.
fn chunk_file(chunk: &AnyChunk) -> Result<Vec<u8>> {
    let (dtype, data): (Dtype, Cow<[u8]>) = match chunk {
        AnyChunk::U8(a) => (Dtype::U8, Cow::Borrowed(a.as_slice())),
        AnyChunk::F32(a) => (
            Dtype::F32,
            Cow::Owned(a.iter().flat_map(|x| x.to_le_bytes()).collect()),
        ),
        AnyChunk::F64(a) => (
            Dtype::F64,
            Cow::Owned(a.iter().flat_map(|x| x.to_le_bytes()).collect()),
        ),
    };
    let size = elem_size(dtype);
    let used = data
        .iter()
        .rposition(|&b| b != 0)
        .map_or(0, |i| i / size + 1);
    let view = safetensors::tensor::TensorView::new(dtype, vec![used], &data[..used * size])?;
    let meta = HashMap::from([("len".to_string(), chunk.len().to_string())]);
    Ok(safetensors::serialize([("data", view)], Some(meta))?)
}

/// A chunk from the bytes of its file.
fn read_chunk(bytes: &[u8]) -> Result<AnyChunk> {
    let st = SafeTensors::deserialize(bytes).map_err(|e| anyhow!("not a safetensors file: {e}"))?;
    let (_, meta) = SafeTensors::read_metadata(bytes)?;
    let len: usize = meta
        .metadata()
        .as_ref()
        .and_then(|m| m.get("len"))
        .and_then(|l| l.parse().ok())
        .context("no chunk length in its metadata")?;
    let t = st
        .tensor("data")
        .map_err(|e| anyhow!("no tensor `data`: {e}"))?;
    let data = t.data();
    let size = elem_size(t.dtype());
    ensure!(
        data.len() <= len * size,
        "holds {} bytes, more than its length of {len}",
        data.len()
    );
    let mut full = data.to_vec();
    full.resize(len * size, 0);
    Ok(match t.dtype() {
        Dtype::U8 => AnyChunk::U8(Arc::new(full)),
        Dtype::F32 => AnyChunk::F32(Arc::new(
            full.chunks_exact(4)
                .map(|b| f32::from_le_bytes(b.try_into().expect("4 bytes")))
                .collect(),
        )),
        Dtype::F64 => AnyChunk::F64(Arc::new(
            full.chunks_exact(8)
                .map(|b| f64::from_le_bytes(b.try_into().expect("8 bytes")))
                .collect(),
        )),
        d => bail!("has elements of type {d:?}, not a replay chunk's"),
    })
}

/// Takes the chunks while a state is serialised: known ones by their id, new ones with a
/// new id.
struct WriteCodec {
    known: HashMap<usize, Known>,
    next: u64,
    /// Every chunk the state references: address → id.
    used: HashMap<usize, u64>,
    fresh: Vec<(u64, AnyChunk)>,
}

impl ChunkCodec for WriteCodec {
    fn put(&mut self, chunk: AnyChunk) -> u64 {
        let addr = chunk.addr();
        if let Some(&id) = self.used.get(&addr) {
            return id;
        }
        let id = match self.known.get(&addr) {
            Some(k) => k.id,
            None => {
                let id = self.next;
                self.next += 1;
                self.fresh.push((id, chunk));
                id
            }
        };
        self.used.insert(addr, id);
        id
    }

    fn get(&mut self, id: u64) -> Result<AnyChunk, String> {
        Err(format!("chunk {id} requested while writing"))
    }
}

/// Hands out the loaded chunks while a state is deserialised.
struct ReadCodec {
    chunks: HashMap<u64, AnyChunk>,
}

impl ChunkCodec for ReadCodec {
    fn put(&mut self, _: AnyChunk) -> u64 {
        0
    }

    fn get(&mut self, id: u64) -> Result<AnyChunk, String> {
        self.chunks.get(&id).cloned().ok_or_else(|| {
            format!("the state refers to replay chunk {id}, which the manifest does not list")
        })
    }
}

impl Checkpointer {
    /// A writer for a run that has no checkpoint yet.
    pub fn new(run: &RunFolder) -> Self {
        Self {
            dir: run.checkpoint_dir(),
            generation: None,
            next_chunk: 1,
            known: HashMap::new(),
            summary_crc: None,
            model_crc: None,
        }
    }

    /// The last generation written or loaded.
    pub fn generation(&self) -> Option<u64> {
        self.generation
    }

    /// Write the next generation: `state` (serialised through [`split`], its replay chunks
    /// by reference), covering `events.jsonl` as it stands, then `summary` as
    /// `summary.json` and `model` as `model.safetensors` (see the module documentation).
    /// On an error before the commit the previous generation stays as it was. Returns the
    /// generation written.
    pub fn save<T: Serialize>(
        &mut self,
        run: &RunFolder,
        state: &T,
        summary: &[u8],
        model: Option<&[u8]>,
    ) -> Result<u64> {
        let generation = self.generation.map_or(0, |g| g + 1);
        let codec = Rc::new(RefCell::new(WriteCodec {
            known: std::mem::take(&mut self.known),
            next: self.next_chunk,
            used: HashMap::new(),
            fresh: Vec::new(),
        }));
        let split = with_chunk_codec(codec.clone(), || split::split(state));
        let codec = Rc::try_unwrap(codec)
            .ok()
            .expect("the codec is not held elsewhere")
            .into_inner();
        let WriteCodec {
            known,
            next,
            used,
            fresh,
        } = codec;
        self.known = known;
        let (skeleton, tensors) = split.context("cannot serialise the run state")?;

        let mut written: Vec<PathBuf> = Vec::new();
        let result = self.write_generation(
            run,
            generation,
            &skeleton,
            &tensors,
            next,
            &used,
            &fresh,
            summary,
            model,
            &mut written,
        );
        let new_known = match result {
            Ok(k) => k,
            Err(e) => {
                for p in &written {
                    std::fs::remove_file(p).ok();
                }
                return Err(e);
            }
        };
        crate::pause::point("save:committed");
        self.known = new_known;
        self.generation = Some(generation);
        self.next_chunk = next;
        self.summary_crc = Some(crc32(summary));
        self.model_crc = model.map(crc32);

        write_atomic(&run.dir().join(crate::runfolder::SUMMARY_FILE), summary)?;
        if let Some(m) = model {
            write_atomic(&self.dir.join(MODEL), m)?;
        }
        crate::pause::point("save:derived");
        self.collect_garbage();
        Ok(generation)
    }

    #[allow(clippy::too_many_arguments)]
    fn write_generation(
        &mut self,
        run: &RunFolder,
        generation: u64,
        skeleton: &serde_json::Value,
        tensors: &[Tensor],
        next_chunk: u64,
        used: &HashMap<usize, u64>,
        fresh: &[(u64, AnyChunk)],
        summary: &[u8],
        model: Option<&[u8]>,
        written: &mut Vec<PathBuf>,
    ) -> Result<HashMap<usize, Known>> {
        let replay = self.dir.join(REPLAY_DIR);
        std::fs::create_dir_all(&replay)
            .with_context(|| format!("cannot create {}", replay.display()))?;
        // 1. New chunks.
        let mut new_known = HashMap::new();
        for (id, chunk) in fresh {
            let bytes = chunk_file(chunk)?;
            let path = chunk_path(&self.dir, *id);
            written.push(path.clone());
            write_synced(&path, &bytes)?;
            new_known.insert(
                chunk.addr(),
                Known {
                    id: *id,
                    chunk: chunk.clone(),
                    bytes: bytes.len() as u64,
                    crc: crc32(&bytes),
                },
            );
        }
        if !fresh.is_empty() {
            sync_dir(&replay)?;
        }
        crate::pause::point("save:chunks");
        // 2. The state file.
        let views = tensors
            .iter()
            .map(|t| {
                let view = safetensors::tensor::TensorView::new(t.dtype, vec![t.len()], &t.data)?;
                Ok((t.name.as_str(), view))
            })
            .collect::<Result<Vec<_>>>()?;
        let meta = HashMap::from([
            (STATE_KEY.to_string(), serde_json::to_string(skeleton)?),
            ("l2d.generation".to_string(), generation.to_string()),
        ]);
        let state =
            safetensors::serialize(views, Some(meta)).context("cannot lay out the state file")?;
        let state_path = self.dir.join(state_name(generation));
        written.push(state_path.clone());
        write_synced(&state_path, &state)?;
        sync_dir(&self.dir)?;
        crate::pause::point("save:state");
        // 3. The manifest: the commit.
        for (&addr, &id) in used {
            if let Some(k) = self.known.get(&addr) {
                new_known.insert(
                    addr,
                    Known {
                        id,
                        chunk: k.chunk.clone(),
                        bytes: k.bytes,
                        crc: k.crc,
                    },
                );
            }
        }
        let mut chunks: Vec<ChunkRef> = new_known
            .values()
            .map(|k| ChunkRef {
                id: k.id,
                bytes: k.bytes,
                crc32: hex(k.crc),
            })
            .collect();
        chunks.sort_by_key(|c| c.id);
        let events = run.events_mark();
        let manifest = Manifest {
            version: VERSION,
            generation,
            written_by: format!("l2d {}", env!("CARGO_PKG_VERSION")),
            config_crc32: hex(crc32(run.config_text().as_bytes())),
            events: EventsRef {
                lines: events.lines,
                bytes: events.bytes,
                crc32: hex(events.crc32),
            },
            summary: DerivedRef {
                crc32: hex(crc32(summary)),
                previous_crc32: self.summary_crc.map(hex),
            },
            model: model.map(|m| DerivedRef {
                crc32: hex(crc32(m)),
                previous_crc32: self.model_crc.map(hex),
            }),
            state: FileRef {
                file: state_name(generation),
                bytes: state.len() as u64,
                crc32: hex(crc32(&state)),
            },
            next_chunk,
            chunks,
        };
        write_atomic(&self.dir.join(MANIFEST), &manifest_bytes(&manifest)?)?;
        Ok(new_known)
    }

    /// Rewrite `summary.json` and `model.safetensors` from the loaded state where they are
    /// not this generation's (a crash came between the commit and their rewrite).
    pub fn refresh_derived(
        &mut self,
        run: &RunFolder,
        summary: &[u8],
        model: Option<&[u8]>,
    ) -> Result<()> {
        let files = [
            (
                run.dir().join(crate::runfolder::SUMMARY_FILE),
                Some(summary),
                self.summary_crc,
            ),
            (self.dir.join(MODEL), model, self.model_crc),
        ];
        for (path, bytes, recorded) in files {
            let Some(bytes) = bytes else { continue };
            let now = crc32(bytes);
            if recorded.is_some_and(|r| r != now) {
                tracing::warn!(
                    "{} rebuilt from the checkpoint differs from what the checkpoint recorded",
                    path.display()
                );
            }
            let on_disk = std::fs::read(&path).ok().map(|b| crc32(&b));
            if on_disk != Some(now) {
                tracing::info!("rewriting {} from the checkpoint", path.display());
                write_atomic(&path, bytes)?;
            }
        }
        Ok(())
    }

    /// Remove files no committed generation references (best effort).
    fn collect_garbage(&self) {
        let Some(generation) = self.generation else {
            return;
        };
        let keep_state = state_name(generation);
        let keep_chunks: HashSet<String> = self
            .known
            .values()
            .map(|k| {
                chunk_path(&self.dir, k.id)
                    .file_name()
                    .expect("a file name")
                    .to_string_lossy()
                    .into_owned()
            })
            .collect();
        let sweep = |dir: &Path, keep: &dyn Fn(&str) -> bool| {
            let Ok(entries) = std::fs::read_dir(dir) else {
                return;
            };
            for e in entries.flatten() {
                let name = e.file_name().to_string_lossy().into_owned();
                if e.path().is_file()
                    && !keep(&name)
                    && let Err(err) = std::fs::remove_file(e.path())
                {
                    tracing::warn!("cannot remove {}: {err}", e.path().display());
                }
            }
        };
        sweep(&self.dir, &|n: &str| {
            n == MANIFEST
                || n == MODEL
                || n == keep_state
                || !(n.starts_with("state-") || n.starts_with('.'))
        });
        sweep(&self.dir.join(REPLAY_DIR), &|n: &str| {
            keep_chunks.contains(n)
        });
    }
}

/// The manifest file: one line, the manifest with its own CRC in front.
fn manifest_bytes(m: &Manifest) -> Result<Vec<u8>> {
    let body = serde_json::to_string(m)?;
    Ok(format!(
        "{{\"format\":\"{FORMAT}\",\"crc32\":\"{}\",\"manifest\":{body}}}\n",
        hex(crc32(body.as_bytes()))
    )
    .into_bytes())
}

fn parse_manifest(path: &Path, bytes: &[u8]) -> Result<Manifest> {
    let what = |why: &str| anyhow!("{}: {why}", path.display());
    let text = std::str::from_utf8(bytes).map_err(|_| what("not text (damaged)"))?;
    let head = format!("{{\"format\":\"{FORMAT}\",\"crc32\":\"");
    let Some(rest) = text.strip_prefix(&head) else {
        if text.is_empty() {
            return Err(what("empty (truncated)"));
        }
        return Err(what("not an l2d checkpoint manifest (damaged?)"));
    };
    let (crc, rest) = rest.split_at_checked(8).ok_or_else(|| what("truncated"))?;
    let body = rest
        .strip_prefix("\",\"manifest\":")
        .ok_or_else(|| what("damaged header"))?;
    let body = body
        .strip_suffix("}\n")
        .ok_or_else(|| what("truncated (its end is missing)"))?;
    if hex(crc32(body.as_bytes())) != crc {
        return Err(what(&format!(
            "checksum mismatch (it records {crc}, its contents give {}): damaged or edited",
            hex(crc32(body.as_bytes()))
        )));
    }
    let m: Manifest =
        serde_json::from_str(body).map_err(|e| what(&format!("bad contents: {e}")))?;
    ensure!(
        m.version == VERSION,
        "{}: checkpoint format version {} (this l2d reads version {VERSION})",
        path.display(),
        m.version
    );
    Ok(m)
}

/// Read a file the manifest lists and check its size and CRC.
fn read_checked(path: &Path, bytes: u64, crc: &str) -> Result<Vec<u8>> {
    let data = std::fs::read(path).map_err(|e| {
        if e.kind() == std::io::ErrorKind::NotFound {
            anyhow!("{}: missing (the checkpoint needs it)", path.display())
        } else {
            anyhow!("{}: cannot read: {e}", path.display())
        }
    })?;
    if data.len() as u64 != bytes {
        bail!(
            "{}: has {} bytes, the checkpoint recorded {bytes}{}",
            path.display(),
            data.len(),
            if (data.len() as u64) < bytes {
                " (truncated)"
            } else {
                ""
            }
        );
    }
    let got = hex(crc32(&data));
    if got != crc {
        bail!(
            "{}: checksum mismatch (CRC-32 {got}, the checkpoint recorded {crc}): damaged",
            path.display()
        );
    }
    Ok(data)
}

/// Check a derived file: this generation's version, the previous one's, or missing.
fn check_derived(path: &Path, d: Option<&DerivedRef>) -> Result<()> {
    let Some(d) = d else { return Ok(()) };
    let Ok(bytes) = std::fs::read(path) else {
        return Ok(());
    };
    let got = hex(crc32(&bytes));
    if got == d.crc32 || d.previous_crc32.as_deref() == Some(got.as_str()) {
        return Ok(());
    }
    bail!(
        "{}: damaged or edited (CRC-32 {got}, the checkpoint recorded {}); it is rebuilt from \
         the checkpoint: delete it and resume again",
        path.display(),
        d.crc32
    )
}

/// Whether `run` has a checkpoint manifest.
pub fn exists(run: &RunFolder) -> bool {
    run.checkpoint_dir().join(MANIFEST).exists()
}

/// Read the run's last checkpoint, checking every file (see the module documentation),
/// and cut `events.jsonl` back to what it covers.
pub fn load<T: DeserializeOwned>(run: &mut RunFolder) -> Result<Loaded<T>> {
    let dir = run.checkpoint_dir();
    let mpath = dir.join(MANIFEST);
    let bytes = std::fs::read(&mpath).map_err(|e| {
        if e.kind() == std::io::ErrorKind::NotFound {
            anyhow!(
                "{}: missing: the run has no checkpoint to resume from",
                mpath.display()
            )
        } else {
            anyhow!("{}: cannot read: {e}", mpath.display())
        }
    })?;
    let m = parse_manifest(&mpath, &bytes)?;

    let config_crc = hex(crc32(run.config_text().as_bytes()));
    if config_crc != m.config_crc32 {
        bail!(
            "{}: differs from the config this run was checkpointed with (CRC-32 {config_crc}, \
             the checkpoint recorded {}): damaged or edited; a resumed run keeps its config \
             (restore the file)",
            run.dir().join(crate::runfolder::CONFIG_FILE).display(),
            m.config_crc32
        );
    }

    let spath = dir.join(&m.state.file);
    let state = read_checked(&spath, m.state.bytes, &m.state.crc32)?;
    let st = SafeTensors::deserialize(&state)
        .map_err(|e| anyhow!("{}: not a valid safetensors file: {e}", spath.display()))?;
    let (_, meta) = SafeTensors::read_metadata(&state)?;
    let skeleton: serde_json::Value = meta
        .metadata()
        .as_ref()
        .and_then(|mm| mm.get(STATE_KEY))
        .ok_or_else(|| anyhow!("{}: no run state in its metadata", spath.display()))
        .and_then(|s| {
            serde_json::from_str(s).map_err(|e| anyhow!("{}: bad run state: {e}", spath.display()))
        })?;
    let tensors: HashMap<String, Tensor> = st
        .tensors()
        .into_iter()
        .map(|(name, t)| {
            (
                name.clone(),
                Tensor {
                    name,
                    dtype: t.dtype(),
                    data: t.data().to_vec(),
                },
            )
        })
        .collect();

    let mut chunks = HashMap::new();
    for c in &m.chunks {
        let path = chunk_path(&dir, c.id);
        let data = read_checked(&path, c.bytes, &c.crc32)?;
        let chunk = read_chunk(&data).map_err(|e| anyhow!("{}: {e:#}", path.display()))?;
        chunks.insert(c.id, chunk);
    }

    check_derived(
        &run.dir().join(crate::runfolder::SUMMARY_FILE),
        Some(&m.summary),
    )?;
    check_derived(&dir.join(MODEL), m.model.as_ref())?;

    let codec = Rc::new(RefCell::new(ReadCodec { chunks }));
    let state: T =
        with_chunk_codec(codec.clone(), || split::join(&skeleton, &tensors)).map_err(|e| {
            anyhow!(
                "{}: does not hold a run state this l2d can read: {e}",
                spath.display()
            )
        })?;
    // Last, as it may cut the file: a refused resume leaves the folder as it was.
    let dropped_event_bytes = run.check_events(&EventsMark {
        lines: m.events.lines,
        bytes: m.events.bytes,
        crc32: u32::from_str_radix(&m.events.crc32, 16)
            .map_err(|_| anyhow!("{}: bad events checksum", mpath.display()))?,
    })?;
    let chunks = Rc::try_unwrap(codec)
        .ok()
        .expect("the codec is not held elsewhere")
        .into_inner()
        .chunks;
    let mut known = HashMap::new();
    for c in &m.chunks {
        let chunk = chunks[&c.id].clone();
        known.insert(
            chunk.addr(),
            Known {
                id: c.id,
                chunk,
                bytes: c.bytes,
                crc: u32::from_str_radix(&c.crc32, 16).unwrap_or_default(),
            },
        );
    }
    let parse = |s: &str| u32::from_str_radix(s, 16).ok();
    let checkpointer = Checkpointer {
        dir,
        generation: Some(m.generation),
        next_chunk: m.next_chunk,
        known,
        summary_crc: parse(&m.summary.crc32),
        model_crc: m.model.as_ref().and_then(|d| parse(&d.crc32)),
    };
    checkpointer.collect_garbage();
    Ok(Loaded {
        state,
        checkpointer,
        generation: m.generation,
        dropped_event_bytes,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::slots::SlotVec;

    #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
    struct Toy {
        weights: Vec<f32>,
        live: SlotVec<u8>,
        undo: Vec<SlotVec<u8>>,
    }

    fn chunk_files(run: &RunFolder) -> usize {
        std::fs::read_dir(run.checkpoint_dir().join(REPLAY_DIR))
            .unwrap()
            .count()
    }

    #[test]
    fn saves_share_chunks_and_a_failed_save_keeps_the_previous_generation() {
        let d = std::env::temp_dir().join(format!("l2d-ckpt-{}", std::process::id()));
        std::fs::remove_dir_all(&d).ok();
        let mut run = RunFolder::create(&d, &serde_json::json!({"seed": 1})).unwrap();
        run.commit_config().unwrap();
        let mut live = SlotVec::<u8>::new(300_000, 1);
        live.set(1, &[7]);
        live.set(299_999, &[9]);
        let mut toy = Toy {
            weights: (0..100).map(|i| i as f32 * 0.25).collect(),
            undo: vec![live.clone()],
            live,
        };
        let mut ck = Checkpointer::new(&run);
        assert_eq!(ck.save(&run, &toy, b"{}\n", Some(b"model")).unwrap(), 0);
        // Live buffer and snapshot share both chunks: each is stored once.
        assert_eq!(chunk_files(&run), 2);
        // One chunk changes: one new file, the unchanged chunk is not written again.
        toy.live.set(2, &[8]);
        run.append_event(&serde_json::json!({"task": "train"}))
            .unwrap();
        assert_eq!(ck.save(&run, &toy, b"{}\n", Some(b"model")).unwrap(), 1);
        assert_eq!(chunk_files(&run), 3);
        let saved = toy.clone();

        // A save that cannot write its state file fails and leaves generation 1.
        toy.live.set(3, &[6]);
        toy.weights[0] = 99.0;
        let blocker = run.checkpoint_dir().join(state_name(2));
        std::fs::create_dir(&blocker).unwrap();
        let e = ck.save(&run, &toy, b"{}\n", Some(b"model")).unwrap_err();
        assert!(
            format!("{e:#}").contains("state-000002.safetensors"),
            "{e:#}"
        );
        assert_eq!(chunk_files(&run), 3, "the failed save's chunk is removed");
        std::fs::remove_dir(&blocker).unwrap();
        drop(ck);
        drop(run);

        let mut run = RunFolder::open(&d).unwrap();
        let loaded = load::<Toy>(&mut run).unwrap();
        assert_eq!(loaded.generation, 1);
        assert_eq!(loaded.state, saved);
        std::fs::remove_dir_all(&d).ok();
    }
}
