//! `panodepth synth` (being written).
#[derive(clap::Args, Debug)]
pub struct SynthArgs {}
pub fn run(_args: SynthArgs) -> anyhow::Result<()> {
    anyhow::bail!("synth is not written yet")
}
