//! Progress bars of the CLI commands: one style helper so that every bar shows its rate with a
//! precision that suits it (indicatif's own `{per_sec}` prints four decimals: "1234.5678/s").

use indicatif::{ProgressState, ProgressStyle};
use std::fmt::Write;

/// `template` with the extra key `{rate}`: items per second, 3 significant digits at most.
pub fn style(template: &str) -> ProgressStyle {
    ProgressStyle::with_template(template)
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .with_key("rate", |state: &ProgressState, w: &mut dyn Write| {
            let _ = w.write_str(&format_rate(state.per_sec()));
        })
        .progress_chars("=> ")
}

/// `1234.5678` → `"1235/s"`, `12.345` → `"12.3/s"`, `0.1234` → `"0.12/s"`.
pub fn format_rate(per_sec: f64) -> String {
    if !per_sec.is_finite() || per_sec <= 0.0 {
        return "–/s".into();
    }
    let decimals = if per_sec >= 100.0 {
        0
    } else if per_sec >= 10.0 {
        1
    } else {
        2
    };
    format!("{per_sec:.decimals$}/s")
}

#[cfg(test)]
mod tests {
    use super::format_rate;

    #[test]
    fn rates_have_sensible_precision() {
        assert_eq!(format_rate(1234.5678), "1235/s");
        assert_eq!(format_rate(12.345), "12.3/s");
        assert_eq!(format_rate(0.1234), "0.12/s");
        assert_eq!(format_rate(0.0), "–/s");
        assert_eq!(format_rate(f64::NAN), "–/s");
    }
}
