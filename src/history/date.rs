//! Calendar dates for the run history: Unix seconds to and from `YYYY-MM-DD[THH:MM[:SS]][Z]`
//! (UTC, the proleptic Gregorian calendar), without a date library.

/// Days since 1970-01-01 of a civil date (H. Hinnant's `days_from_civil`).
pub fn days_from_civil(y: i64, m: u32, d: u32) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = if y >= 0 { y } else { y - 399 } / 400;
    let yoe = y - era * 400;
    let mp = (m as i64 + 9) % 12;
    let doy = (153 * mp + 2) / 5 + d as i64 - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

/// The civil date `(year, month, day)` of a day number since 1970-01-01.
pub fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = if z >= 0 { z } else { z - 146_096 } / 146_097;
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let y = yoe + era * 400 + i64::from(m <= 2);
    (y, m, d)
}

/// `YYYY-MM-DD` of Unix seconds (UTC).
pub fn format_date(unix: f64) -> String {
    let (y, m, d) = civil_from_days((unix / 86_400.0).floor() as i64);
    format!("{y:04}-{m:02}-{d:02}")
}

/// `YYYY-MM-DDTHH:MM:SSZ` of Unix seconds (UTC, whole seconds).
pub fn format_datetime(unix: f64) -> String {
    let s = unix.floor() as i64;
    let (day, sec) = (s.div_euclid(86_400), s.rem_euclid(86_400));
    let (y, m, d) = civil_from_days(day);
    format!("{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z", sec / 3600, sec / 60 % 60, sec % 60)
}

/// Parses `YYYY-MM-DD`, optionally followed by `T` or a space and `HH:MM` or `HH:MM:SS`, and an
/// optional `Z`: UTC Unix seconds. `None` when it is not such a date.
pub fn parse_datetime(s: &str) -> Option<f64> {
    let s = s.trim();
    let s = s.strip_suffix('Z').unwrap_or(s);
    let (date, time) = match s.find(['T', ' ']) {
        Some(i) => (&s[..i], Some(&s[i + 1..])),
        None => (s, None),
    };
    let mut parts = date.split('-');
    let y: i64 = parts.next()?.parse().ok()?;
    let m: u32 = parts.next()?.parse().ok()?;
    let d: u32 = parts.next()?.parse().ok()?;
    if parts.next().is_some() || !(1..=12).contains(&m) || d < 1 || d > days_in_month(y, m) {
        return None;
    }
    let mut secs = 0.0;
    if let Some(t) = time {
        let f: Vec<&str> = t.split(':').collect();
        if !(2..=3).contains(&f.len()) {
            return None;
        }
        let h: u32 = f[0].parse().ok()?;
        let mi: u32 = f[1].parse().ok()?;
        let se: f64 = if f.len() == 3 { f[2].parse().ok()? } else { 0.0 };
        if h > 23 || mi > 59 || !(0.0..60.0).contains(&se) {
            return None;
        }
        secs = f64::from(h * 3600 + mi * 60) + se;
    }
    Some(days_from_civil(y, m, d) as f64 * 86_400.0 + secs)
}

fn days_in_month(y: i64, m: u32) -> u32 {
    match m {
        2 if (y % 4 == 0 && y % 100 != 0) || y % 400 == 0 => 29,
        2 => 28,
        4 | 6 | 9 | 11 => 30,
        _ => 31,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_dates() {
        // `date -u -d 2024-03-01 +%s` = 1709251200; 2000-02-29 = 951782400.
        assert_eq!(parse_datetime("2024-03-01"), Some(1_709_251_200.0));
        assert_eq!(parse_datetime("2000-02-29T00:00:00Z"), Some(951_782_400.0));
        assert_eq!(parse_datetime("2024-03-01 06:30"), Some(1_709_251_200.0 + 6.0 * 3600.0 + 1800.0));
        assert_eq!(format_datetime(1_709_274_600.0), "2024-03-01T06:30:00Z");
        assert_eq!(format_date(951_782_400.0 + 86_399.0), "2000-02-29");
        for bad in ["2023-02-29", "2024-13-01", "2024-1", "yesterday", "2024-01-01T25:00"] {
            assert_eq!(parse_datetime(bad), None, "{bad}");
        }
        for z in [-800_000, -1, 0, 1, 59, 19_000, 2_000_000] {
            let (y, m, d) = civil_from_days(z);
            assert_eq!(days_from_civil(y, m, d), z);
        }
    }
}
