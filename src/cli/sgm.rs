//! `panodepth sgm` (being written).
#[derive(clap::Args, Debug)]
pub struct SgmArgs {}
pub fn run(_args: SgmArgs) -> anyhow::Result<()> {
    anyhow::bail!("sgm is not written yet")
}
