//! report.md and its figures.
use super::spec::Spec;
use super::summary::Summary;
use super::table::Row;
use anyhow::Result;
use std::path::Path;

pub fn write(out: &Path, spec: &Spec, s: &Summary, _rows: &[Row], _worst: &[&Row]) -> Result<()> {
    let md = format!("# Campaign {}\n\n{} runs\n", spec.name, s.runs);
    std::fs::write(out.join("report.md"), md)?;
    Ok(())
}
