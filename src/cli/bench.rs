//! `panodepth bench …` (being written).
#[derive(clap::Subcommand, Debug)]
pub enum BenchCommand {
    /// (being written)
    Sgm,
}
pub fn run(_cmd: BenchCommand) -> anyhow::Result<()> {
    anyhow::bail!("bench is not written yet")
}
