//! `pmtemp convert`: between CSV, Parquet and `.pmrec` (and from MDF4), formats by
//! extension, streaming (MDF4 excepted) so that captures larger than memory convert too.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;

use pmtemp_recording::{ColumnMap, ReadOptions, RecordingReader, RecordingWriter};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Recording to read (.csv, .parquet, .mf4 or .pmrec).
    pub input: PathBuf,
    /// Recording to write (.csv, .parquet or .pmrec); written as OUT.partial and renamed when done.
    pub output: PathBuf,
    /// Read file columns under other names: TARGET=SOURCE or TARGET=SOURCE*FACTOR,
    /// comma-separated or repeated (e.g. vq_ref_v=u_q,iq_a=i_q*1.2247).
    #[arg(long, value_delimiter = ',')]
    pub columns: Vec<String>,
    /// Pole pairs for converting speed_rpm to omega_e_rad_s (if the file has no
    /// `# pole_pairs=N` line).
    #[arg(long)]
    pub pole_pairs: Option<u32>,
    /// For files without t_s sampled at a fixed rate: seconds between rows.
    #[arg(long)]
    pub sample_period_s: Option<f64>,
    /// Binary input: keep the intact rows before a truncation or damaged block instead of
    /// failing.
    #[arg(long)]
    pub salvage: bool,
}

/// Rows per chunk: bounded memory, and large enough that per-chunk costs vanish.
const CHUNK_ROWS: usize = 1 << 16;

pub fn run(args: Args) -> anyhow::Result<()> {
    let opts = ReadOptions {
        column_map: ColumnMap::parse(&args.columns)?,
        pole_pairs: args.pole_pairs,
        sample_period_s: args.sample_period_s,
        salvage: args.salvage,
        ..ReadOptions::default()
    };
    let started = Instant::now();
    let mut reader = RecordingReader::open(&args.input, &opts)?;
    let columns = reader.channel_names();
    let mut writer = RecordingWriter::create_replacing(&args.output, reader.metadata(), &columns)?;
    let mut rows = 0usize;
    let copied = (|| {
        while let Some(chunk) = reader.next_chunk(CHUNK_ROWS)? {
            writer.write_recording(&chunk)?;
            rows += chunk.len();
        }
        Ok::<_, pmtemp_recording::RecordingError>(())
    })();
    if let Err(e) = copied {
        writer.abandon();
        return Err(e).with_context(|| {
            format!(
                "converting {} to {} failed; nothing was written",
                args.input.display(),
                args.output.display()
            )
        });
    }
    writer.finish()?;
    if let Some(e) = reader.salvaged() {
        eprintln!("warning: {e}\nwarning: salvaged the {rows} intact rows before it");
    }
    eprintln!(
        "wrote {rows} rows × {} channels to {} in {:.2} s",
        columns.len(),
        args.output.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}
