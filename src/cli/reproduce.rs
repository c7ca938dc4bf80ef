//! `torquelab reproduce`: placeholder replaced below.
use std::path::Path;
pub fn write(_out: &Path) -> anyhow::Result<()> {
    anyhow::bail!("not yet")
}
