//! The results store: where a study's shards are kept, one immutable Parquet object per
//! shard, through the `object_store` crate. The embedded default is a directory under the data
//! directory (no server needed); `--results-url s3://BUCKET/PREFIX` puts them in S3-compatible
//! object storage (the `AWS_*` environment variables give the endpoint, region and
//! credentials, as for the AWS tools); a node in memory keeps them in memory.
//!
//! An object's key is fixed by its job and shard (`jobs/{job}/shard-{shard:06}.parquet` under
//! the prefix), and its SHA-256 is kept in the shard's row: a shard written again after a crash
//! writes the same bytes under the same key, and a read checks what it got.

use std::sync::Arc;

use bytes::Bytes;
use futures_util::TryStreamExt;
use object_store::path::Path;
use object_store::{ObjectStore, ObjectStoreExt, PutPayload};
use sha2::{Digest, Sha256};
use uuid::Uuid;

/// Why the results store refused or failed, with what was being done.
#[derive(Debug, thiserror::Error)]
#[error("results store: {0}")]
pub struct ResultsError(String);

impl ResultsError {
    fn new(message: impl Into<String>) -> Self {
        Self(message.into())
    }
}

/// Where shards' objects live.
#[derive(Clone)]
pub struct ResultsStore {
    objects: Arc<dyn ObjectStore>,
    prefix: Path,
    /// What logs and the readiness answer call it (no credentials).
    name: String,
}

impl std::fmt::Debug for ResultsStore {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ResultsStore").field("at", &self.name).finish()
    }
}

fn failed(what: &str) -> impl Fn(object_store::Error) -> ResultsError + '_ {
    move |e| ResultsError::new(format!("{what}: {e}"))
}

impl ResultsStore {
    /// Objects in memory, gone with the process (a node whose job store is in memory).
    pub fn in_memory() -> Self {
        Self {
            objects: Arc::new(object_store::memory::InMemory::new()),
            prefix: Path::default(),
            name: "memory".into(),
        }
    }

    /// Objects as files under `dir` (created if needed).
    pub fn local(dir: &std::path::Path) -> Result<Self, ResultsError> {
        std::fs::create_dir_all(dir)
            .map_err(|e| ResultsError::new(format!("creating {}: {e}", dir.display())))?;
        let objects = object_store::local::LocalFileSystem::new_with_prefix(dir)
            .map_err(failed("opening the results directory"))?;
        Ok(Self { objects: Arc::new(objects), prefix: Path::default(), name: dir.display().to_string() })
    }

    /// The store a URL names: `s3://BUCKET/PREFIX` (settings from the `AWS_*` environment
    /// variables: `AWS_ENDPOINT_URL`, `AWS_REGION`, `AWS_ACCESS_KEY_ID`,
    /// `AWS_SECRET_ACCESS_KEY`, `AWS_ALLOW_HTTP`, ...), `gs://`, `az://`, `file:///DIR` or `memory:///`.
    pub fn from_url(url: &str) -> Result<Self, ResultsError> {
        let parsed =
            url::Url::parse(url).map_err(|e| ResultsError::new(format!("the results URL {url:?}: {e}")))?;
        if parsed.scheme() == "file" {
            let dir = parsed.to_file_path().map_err(|()| {
                ResultsError::new(format!("the results URL {url:?} names no local directory"))
            })?;
            return Self::local(&dir);
        }
        let options: Vec<(String, String)> = std::env::vars()
            .filter(|(k, _)| k.starts_with("AWS_") || k.starts_with("GOOGLE_") || k.starts_with("AZURE_"))
            .map(|(k, v)| (k.to_ascii_lowercase(), v))
            .collect();
        let (objects, prefix) = object_store::parse_url_opts(&parsed, options)
            .map_err(|e| ResultsError::new(format!("opening the results store {url:?}: {e}")))?;
        let name = format!("{}://{}/{}", parsed.scheme(), parsed.host_str().unwrap_or(""), prefix);
        Ok(Self { objects: Arc::from(objects), prefix, name })
    }

    /// What it is called in logs.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The key of a shard's object.
    pub fn shard_key(&self, job: Uuid, shard: usize) -> Path {
        self.prefix.clone().join("jobs").join(job.to_string()).join(format!("shard-{shard:06}.parquet"))
    }

    /// The key of a shard's kept series (beside the tables, so a dataset over a job's tables
    /// holds tables only).
    pub fn series_key(&self, job: Uuid, shard: usize) -> Path {
        self.prefix.clone().join("series").join(job.to_string()).join(format!("shard-{shard:06}.parquet"))
    }

    /// Writes a shard's kept series; its key and SHA-256 (hex).
    pub async fn put_series(
        &self,
        job: Uuid,
        shard: usize,
        bytes: Bytes,
    ) -> Result<(String, String), ResultsError> {
        self.put(self.series_key(job, shard), bytes, "writing a shard's series").await
    }

    async fn put(
        &self,
        key: Path,
        bytes: Bytes,
        what: &'static str,
    ) -> Result<(String, String), ResultsError> {
        let checksum = sha256(&bytes);
        self.objects.put(&key, PutPayload::from_bytes(bytes)).await.map_err(failed(what))?;
        Ok((key.to_string(), checksum))
    }

    /// Writes a shard's object; its key and SHA-256 (hex).
    pub async fn put_shard(
        &self,
        job: Uuid,
        shard: usize,
        bytes: Bytes,
    ) -> Result<(String, String), ResultsError> {
        self.put(self.shard_key(job, shard), bytes, "writing a shard's results").await
    }

    /// Reads the object at `key`, checked against its SHA-256.
    pub async fn get(&self, key: &str, checksum: &str) -> Result<Bytes, ResultsError> {
        let path = Path::parse(key).map_err(|e| ResultsError::new(format!("a shard's key {key:?}: {e}")))?;
        let bytes = self
            .objects
            .get(&path)
            .await
            .map_err(failed("reading a shard's results"))?
            .bytes()
            .await
            .map_err(failed("reading a shard's results"))?;
        let found = sha256(&bytes);
        if found != checksum {
            return Err(ResultsError::new(format!(
                "the results object {key} has SHA-256 {found}, its shard was committed with {checksum}"
            )));
        }
        Ok(bytes)
    }

    /// Removes every object of a job (its retention ended).
    pub async fn delete_job(&self, job: Uuid) -> Result<(), ResultsError> {
        for top in ["jobs", "series"] {
            let prefix = self.prefix.clone().join(top).join(job.to_string());
            let keys: Vec<Path> = self
                .objects
                .list(Some(&prefix))
                .map_ok(|meta| meta.location)
                .try_collect()
                .await
                .map_err(failed("listing a job's results"))?;
            for key in keys {
                self.objects.delete(&key).await.map_err(failed("removing a job's results"))?;
            }
        }
        Ok(())
    }

    /// True when the store answers (a listing of the prefix).
    pub async fn answers(&self) -> bool {
        let mut listing = self.objects.list(Some(&self.prefix));
        listing.try_next().await.is_ok()
    }
}

/// SHA-256 in hex.
pub fn sha256(bytes: &[u8]) -> String {
    Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}
