//! `pmtemp estimate`.

#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`pmtemp estimate` is not implemented yet (issue 4)")
}
