//! `runs.parquet`: one row per run, every sampled input and every outcome figure, one flat column
//! per leaf of the row's serde form (`start_m_0`, `mismatch_mass`, ...). Written and read with
//! the `parquet` crate alone (no arrow); missing figures are nulls.
use super::run::RunResult;
use super::sample::RunInputs;
use anyhow::{bail, Context, Result};
use parquet::basic::{ConvertedType, LogicalType, Repetition, Type as Physical};
use parquet::data_type::{BoolType, ByteArray, ByteArrayType, DoubleType, Int64Type};
use parquet::file::properties::WriterProperties;
use parquet::file::reader::{FileReader, SerializedFileReader};
use parquet::file::writer::SerializedFileWriter;
use parquet::record::Field;
use parquet::schema::types::Type;
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};
use std::path::Path;
use std::sync::Arc;

/// One run: what was drawn, what happened, and how long it took (the only timing column).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Row {
    pub inputs: RunInputs,
    pub result: RunResult,
    pub wall_us: u64,
}

/// Columns that depend on the machine, not on the inputs.
pub const TIMING_COLUMNS: [&str; 1] = ["wall_us"];

#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    F64,
    U64,
    Bool,
    Str,
}

struct Column {
    name: String,
    /// Where the leaf sits in the row's serde form.
    path: Vec<String>,
    kind: Kind,
    optional: bool,
}

fn leaves(v: &Value, path: &mut Vec<String>, out: &mut Vec<(Vec<String>, Value)>) {
    match v {
        Value::Object(m) => {
            for (k, x) in m {
                path.push(k.clone());
                leaves(x, path, out);
                path.pop();
            }
        }
        Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                path.push(i.to_string());
                leaves(x, path, out);
                path.pop();
            }
        }
        _ => out.push((path.clone(), v.clone())),
    }
}

fn flatten(row: &Row) -> Result<Vec<(Vec<String>, Value)>> {
    let v = serde_json::to_value(row)?;
    let mut out = Vec::new();
    leaves(&v, &mut Vec::new(), &mut out);
    Ok(out)
}

/// The column layout, from a row whose every optional figure is present.
fn columns() -> Result<Vec<Column>> {
    let example = example_row();
    let mut cols = Vec::new();
    for (path, v) in flatten(&example)? {
        let kind = match &v {
            Value::Bool(_) => Kind::Bool,
            Value::String(_) => Kind::Str,
            Value::Number(n) if n.is_f64() => Kind::F64,
            Value::Number(_) => Kind::U64,
            _ => bail!("unexpected leaf {path:?}"),
        };
        // Top-level groups (inputs, result) are not part of the column name.
        let start = usize::from(path.len() > 1 && path[0] != "wall_us");
        let name = path[start..].join("_");
        let optional = path[0] == "result" && optional_result(&path[1]);
        cols.push(Column {
            name,
            path,
            kind,
            optional,
        });
    }
    Ok(cols)
}

fn optional_result(field: &str) -> bool {
    let r = serde_json::to_value(example_result()).unwrap_or(Value::Null);
    let none = serde_json::to_value(none_result()).unwrap_or(Value::Null);
    r.get(field).is_some() && none.get(field) == Some(&Value::Null)
}

fn example_result() -> RunResult {
    let mut r = none_result();
    let x = Some(1.5);
    r.detection_latency_ms = x;
    r.failure_speed_m_s = x;
    r.failure_tilt_deg = x;
    r.failure_altitude_m = x;
    r.failure_climb_m_s = x;
    r.max_tilt_deg = x;
    r.altitude_gain_m = x;
    r.max_distance_m = x;
    r.contact_vertical_speed_m_s = x;
    r.contact_horizontal_speed_m_s = x;
    r.contact_tilt_deg = x;
    r.contact_miss_m = x;
    r.landing_error_m = x;
    r.touchdown_speed_m_s = x;
    r.handover_tilt_deg = x;
    r.handover_s = x;
    r.emergency_latency_ms = x;
    r.confirmation_latency_ms = x;
    r
}

fn none_result() -> RunResult {
    RunResult {
        outcome: super::run::Outcome::Landed,
        timeout: false,
        detected: false,
        missed: false,
        false_alarm: false,
        detection_latency_ms: None,
        failure_speed_m_s: None,
        failure_tilt_deg: None,
        failure_altitude_m: None,
        failure_climb_m_s: None,
        max_tilt_deg: None,
        altitude_gain_m: None,
        max_distance_m: None,
        contact_vertical_speed_m_s: None,
        contact_horizontal_speed_m_s: None,
        contact_tilt_deg: None,
        contact_miss_m: None,
        landing_error_m: None,
        touchdown_speed_m_s: None,
        flight_s: 1.5,
        terminated_by_tilt: false,
        termination: String::new(),
        fallback_rung: 0,
        handover_tilt_deg: None,
        handover_s: None,
        degraded: false,
        escalation: String::new(),
        emergency_latency_ms: None,
        confirmation_latency_ms: None,
    }
}

fn example_row() -> Row {
    Row {
        inputs: RunInputs {
            index: 1,
            start_m: [1.5; 3],
            heading_deg: 1.5,
            setpoint_m: [1.5; 3],
            failure_after_s: 1.5,
            motor: 1,
            kind: super::spec::FailKind::Off,
            thrust_fraction: 1.5,
            wind_m_s: 1.5,
            wind_toward_deg: 1.5,
            gust_m_s: 1.5,
            latency_s: 1.5,
            noise_seed: 1,
            mismatch: crate::sim::mismatch::Factors::from_array([1.5; 7]),
        },
        result: example_result(),
        wall_us: 1,
    }
}

fn schema(cols: &[Column]) -> Result<Type> {
    let mut fields = Vec::new();
    for c in cols {
        let rep = if c.optional {
            Repetition::OPTIONAL
        } else {
            Repetition::REQUIRED
        };
        let b = match c.kind {
            Kind::F64 => Type::primitive_type_builder(&c.name, Physical::DOUBLE),
            Kind::U64 => Type::primitive_type_builder(&c.name, Physical::INT64).with_logical_type(
                Some(LogicalType::Integer {
                    bit_width: 64,
                    is_signed: false,
                }),
            ),
            Kind::Bool => Type::primitive_type_builder(&c.name, Physical::BOOLEAN),
            Kind::Str => Type::primitive_type_builder(&c.name, Physical::BYTE_ARRAY)
                .with_logical_type(Some(LogicalType::String))
                .with_converted_type(ConvertedType::UTF8),
        };
        fields.push(Arc::new(b.with_repetition(rep).build()?));
    }
    Ok(Type::group_type_builder("run")
        .with_fields(fields)
        .build()?)
}

/// Write the rows (already in run-index order).
pub fn write(path: &Path, rows: &[Row]) -> Result<()> {
    let cols = columns()?;
    let flat: Vec<Vec<(Vec<String>, Value)>> = rows.iter().map(flatten).collect::<Result<_>>()?;
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let props = Arc::new(WriterProperties::builder().build());
    let mut w = SerializedFileWriter::new(file, Arc::new(schema(&cols)?), props)?;
    // One row group per 100,000 rows keeps memory bounded on big merges.
    for chunk in flat.chunks(100_000) {
        let mut rg = w.next_row_group()?;
        for (ci, c) in cols.iter().enumerate() {
            // Every row flattens to the same leaves in the same order.
            let vals: Vec<&Value> = chunk
                .iter()
                .map(|r| match r.get(ci) {
                    Some((p, v)) if *p == c.path => v,
                    _ => &Value::Null,
                })
                .collect();
            let def: Vec<i16> = vals.iter().map(|v| i16::from(!v.is_null())).collect();
            let present = vals.iter().filter(|v| !v.is_null());
            let def = if c.optional { Some(&def[..]) } else { None };
            let mut cw = rg.next_column()?.context("column count")?;
            match c.kind {
                Kind::F64 => {
                    let x: Vec<f64> = present.map(|v| v.as_f64().unwrap_or(f64::NAN)).collect();
                    cw.typed::<DoubleType>().write_batch(&x, def, None)?;
                }
                Kind::U64 => {
                    let x: Vec<i64> = present.map(|v| v.as_u64().unwrap_or(0) as i64).collect();
                    cw.typed::<Int64Type>().write_batch(&x, def, None)?;
                }
                Kind::Bool => {
                    let x: Vec<bool> = present.map(|v| v.as_bool().unwrap_or(false)).collect();
                    cw.typed::<BoolType>().write_batch(&x, def, None)?;
                }
                Kind::Str => {
                    let x: Vec<ByteArray> = present
                        .map(|v| ByteArray::from(v.as_str().unwrap_or("")))
                        .collect();
                    cw.typed::<ByteArrayType>().write_batch(&x, def, None)?;
                }
            }
            cw.close()?;
        }
        rg.close()?;
    }
    w.close()?;
    Ok(())
}

fn insert(root: &mut Value, path: &[String], v: Value) {
    let mut cur = root;
    for (i, seg) in path.iter().enumerate() {
        let last = i + 1 == path.len();
        let next_is_index = !last && path[i + 1].parse::<usize>().is_ok();
        match cur {
            Value::Array(a) => {
                let k: usize = seg.parse().unwrap_or(0);
                while a.len() <= k {
                    a.push(Value::Null);
                }
                if last {
                    a[k] = v;
                    return;
                }
                if a[k].is_null() {
                    a[k] = if next_is_index {
                        Value::Array(Vec::new())
                    } else {
                        Value::Object(Map::new())
                    };
                }
                cur = &mut a[k];
            }
            Value::Object(m) => {
                if last {
                    m.insert(seg.clone(), v);
                    return;
                }
                cur = m.entry(seg.clone()).or_insert_with(|| {
                    if next_is_index {
                        Value::Array(Vec::new())
                    } else {
                        Value::Object(Map::new())
                    }
                });
            }
            _ => return,
        }
    }
}

/// Read a `runs.parquet` back into rows.
pub fn read(path: &Path) -> Result<Vec<Row>> {
    let cols = columns()?;
    let file = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let reader = SerializedFileReader::new(file)?;
    let mut rows = Vec::new();
    for r in reader.get_row_iter(None)? {
        let r = r?;
        let mut root = Value::Object(Map::new());
        for (name, field) in r.get_column_iter() {
            let Some(c) = cols.iter().find(|c| c.name == *name) else {
                bail!("{}: unknown column {name}", path.display());
            };
            let v = match field {
                Field::Null => Value::Null,
                Field::Bool(b) => Value::Bool(*b),
                Field::Double(x) => serde_json::Number::from_f64(*x)
                    .map(Value::Number)
                    .unwrap_or(Value::Null),
                Field::ULong(x) => Value::from(*x),
                Field::Long(x) => Value::from(*x as u64),
                Field::Str(s) => Value::String(s.clone()),
                other => bail!("{}: column {name}: unexpected {other:?}", path.display()),
            };
            insert(&mut root, &c.path, v);
        }
        rows.push(serde_json::from_value(root).with_context(|| format!("{}", path.display()))?);
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_round_trip_through_parquet_exactly() {
        let mut a = example_row();
        a.inputs.noise_seed = u64::MAX - 3;
        a.inputs.heading_deg = std::f64::consts::PI;
        let mut b = example_row();
        b.result = none_result();
        b.inputs.index = 2;
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("runs.parquet");
        write(&p, &[a.clone(), b.clone()]).expect("write");
        assert_eq!(read(&p).expect("read"), vec![a, b]);
    }
}
