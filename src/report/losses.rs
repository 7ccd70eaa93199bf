//! `losses.csv`: the per-epoch training record, one row per epoch, so that a training can be
//! inspected (or its curves redrawn) long after it ran, with any spreadsheet or plotting tool.
//!
//! Floats are written in Rust's shortest round-trip form, so reading the file back gives the
//! same bits; absent optional values are empty fields.

use std::path::Path;

use crate::fsutil::write_atomic;

use super::ReportError;
use super::types::{EpochRecord, TrainingCurve};

/// The header line, in this column order.
pub const LOSSES_HEADER: [&str; 7] =
    ["epoch", "train_loss", "train_recon", "train_kl", "holdout_loss", "val_auroc", "seconds"];

fn opt(v: Option<f64>) -> String {
    v.map(|v| v.to_string()).unwrap_or_default()
}

/// Writes the epochs of `curve` to `path` (atomically).
pub fn write_losses_csv(path: &Path, curve: &TrainingCurve) -> Result<(), ReportError> {
    write_atomic(path, |w| {
        let mut out = ::csv::Writer::from_writer(w);
        out.write_record(LOSSES_HEADER)?;
        for e in &curve.epochs {
            out.write_record([
                e.epoch.to_string(),
                e.train_loss.to_string(),
                e.train_recon.to_string(),
                e.train_kl.to_string(),
                opt(e.holdout_loss),
                opt(e.val_auroc),
                e.seconds.to_string(),
            ])?;
        }
        out.flush()
    })
    .map_err(|source| ReportError::Io { path: path.to_path_buf(), source })
}

/// Reads a `losses.csv` written by [`write_losses_csv`]. Columns are found by name (extra
/// columns are ignored, so a newer writer stays readable); every error names the file, the
/// line and the column.
pub fn read_losses_csv(path: &Path) -> Result<Vec<EpochRecord>, ReportError> {
    let csv_err = |line: u64, message: String| ReportError::Csv { path: path.to_path_buf(), line, message };
    let mut rd = ::csv::ReaderBuilder::new().has_headers(true).from_path(path).map_err(|e| match e.into_kind() {
        ::csv::ErrorKind::Io(source) => ReportError::Io { path: path.to_path_buf(), source },
        other => csv_err(1, format!("{other:?}")),
    })?;
    let headers = rd.headers().map_err(|e| csv_err(1, e.to_string()))?.clone();
    let mut col = [0usize; 7];
    for (slot, name) in col.iter_mut().zip(LOSSES_HEADER) {
        *slot = headers
            .iter()
            .position(|h| h.trim() == name)
            .ok_or_else(|| csv_err(1, format!("missing column {name}")))?;
    }
    let mut out = Vec::new();
    for rec in rd.records() {
        let rec = rec.map_err(|e| {
            let line = e.position().map_or(0, |p| p.line());
            csv_err(line, e.to_string())
        })?;
        let line = rec.position().map_or(0, |p| p.line());
        let field = |k: usize| rec.get(col[k]).unwrap_or("").trim();
        let num = |k: usize| -> Result<Option<f64>, ReportError> {
            let s = field(k);
            if s.is_empty() {
                return Ok(None);
            }
            s.parse::<f64>()
                .map(Some)
                .map_err(|_| csv_err(line, format!("column {}: {s:?} is not a number", LOSSES_HEADER[k])))
        };
        let req = |k: usize| -> Result<f64, ReportError> {
            num(k)?.ok_or_else(|| csv_err(line, format!("column {} is empty", LOSSES_HEADER[k])))
        };
        let epoch = field(0)
            .parse::<usize>()
            .map_err(|_| csv_err(line, format!("column epoch: {:?} is not an epoch number", field(0))))?;
        out.push(EpochRecord {
            epoch,
            train_loss: req(1)?,
            train_recon: req(2)?,
            train_kl: req(3)?,
            holdout_loss: num(4)?,
            val_auroc: num(5)?,
            seconds: req(6)?,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(epoch: usize, holdout: Option<f64>) -> EpochRecord {
        EpochRecord {
            epoch,
            train_recon: 0.1 + 1.0 / 3.0,
            train_kl: 1e-7 * epoch as f64,
            train_loss: 0.5 / epoch as f64,
            holdout_loss: holdout,
            val_auroc: None,
            seconds: 1.25,
        }
    }

    #[test]
    fn round_trip_is_exact() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("losses.csv");
        let mut epochs = vec![rec(1, Some(0.7)), rec(2, None), rec(3, Some(f64::NAN))];
        epochs[1].val_auroc = Some(0.875);
        write_losses_csv(&p, &TrainingCurve { epochs: epochs.clone(), best_epoch: Some(1) }).unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        assert_eq!(text.lines().next(), Some("epoch,train_loss,train_recon,train_kl,holdout_loss,val_auroc,seconds"));
        let back = read_losses_csv(&p).unwrap();
        assert_eq!(back.len(), 3);
        assert_eq!(back[0], epochs[0]);
        assert_eq!(back[1], epochs[1]);
        assert!(back[2].holdout_loss.unwrap().is_nan());
        assert_eq!(back[0].train_recon.to_bits(), epochs[0].train_recon.to_bits());
    }

    #[test]
    fn columns_found_by_name_and_errors_name_line_and_column() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("l.csv");
        std::fs::write(
            &p,
            "seconds,epoch,extra,train_loss,train_recon,train_kl,holdout_loss,val_auroc\n2,1,x,0.5,0.4,0.1,,\n",
        )
        .unwrap();
        let r = read_losses_csv(&p).unwrap();
        assert_eq!((r[0].epoch, r[0].seconds, r[0].train_loss), (1, 2.0, 0.5));

        std::fs::write(&p, "epoch,train_loss,train_recon,train_kl,holdout_loss,val_auroc,seconds\n1,0.5,0.4,0.1,,,1\n2,abc,0.4,0.1,,,1\n").unwrap();
        let e = read_losses_csv(&p).unwrap_err().to_string();
        assert!(e.contains("l.csv") && e.contains("line 3") && e.contains("train_loss"), "{e}");

        std::fs::write(&p, "epoch,train_loss\n1,0.5\n").unwrap();
        let e = read_losses_csv(&p).unwrap_err().to_string();
        assert!(e.contains("missing column train_recon"), "{e}");

        let e = read_losses_csv(&dir.path().join("none.csv")).unwrap_err().to_string();
        assert!(e.contains("none.csv"), "{e}");
    }
}
