//! The gains `usv tune` moves, by their parameter names, and how the
//! optimiser's unbounded coordinates map onto them.
//!
//! A coordinate x moves a gain from its shipped value g0: logarithmically,
//! g = g0 exp(s x), for gains that only make sense with one sign (a gain
//! changes by a factor, and its sign can never flip), or linearly,
//! g = g0 + s x, for a share or a rate that may reach zero. The scale s makes
//! x = 1 a sensible first step, so CMA-ES starts with sigma 1 at x = 0, the
//! shipped gains. Nothing is clamped: a value outside its table range or a
//! set the sampled-data check refuses is a refused candidate.

use autopilot::control::ControllerKind;
use autopilot::params::Params;

/// How a coordinate moves its gain.
#[derive(Clone, Copy, Debug)]
pub enum Scale {
    /// g0 exp(s x).
    Log(f64),
    /// g0 + s x.
    Lin(f64),
}

/// One tuned gain: the parameters it sets (tied ones move together) and its scale.
#[derive(Clone, Copy, Debug)]
pub struct Knob {
    /// Parameter names (MAVLink), all set to the one value.
    pub names: &'static [&'static str],
    /// Coordinate to value.
    pub scale: Scale,
}

const fn log(names: &'static [&'static str], s: f64) -> Knob {
    Knob {
        names,
        scale: Scale::Log(s),
    }
}

const fn lin(names: &'static [&'static str], s: f64) -> Knob {
    Knob {
        names,
        scale: Scale::Lin(s),
    }
}

/// IDA-PBC: Kd (eq. 30, Kd1 = Kd2), S22 (eq. 38), delta, the observer's
/// alpha (eqs. 16-19, one value for the three axes) and its current gain,
/// and the CG compensation's yaw budget and heading bandwidth.
pub const IDA_PBC: [Knob; 8] = [
    log(&["IDA_KD1"], 0.3),
    log(&["IDA_S22_U"], 0.4),
    log(&["IDA_S22_R"], 0.4),
    log(&["IDA_DELTA"], 0.25),
    log(&["OBS_ALPHA_U", "OBS_ALPHA_V", "OBS_ALPHA_R"], 0.4),
    lin(&["OBS_CUR_GAIN"], 0.05),
    lin(&["IDA_CG_YAWFRAC"], 0.08),
    log(&["IDA_CG_HDG_BW"], 0.3),
];

/// The baseline's loop gains and feed-forwards (speed and rate limits stay).
pub const LOS_PID: [Knob; 9] = [
    log(&["LOS_POS_P"], 0.3),
    log(&["LOS_HDG_P"], 0.3),
    log(&["LOS_SPD_P"], 0.3),
    log(&["LOS_SPD_I"], 0.3),
    log(&["LOS_SPD_FF"], 0.3),
    log(&["LOS_RAT_P"], 0.3),
    log(&["LOS_RAT_I"], 0.3),
    log(&["LOS_RAT_FF"], 0.3),
    log(&["LOS_RAT_D"], 0.3),
];

/// The knobs of `controller`.
pub fn of(controller: ControllerKind) -> &'static [Knob] {
    match controller {
        ControllerKind::IdaPbc => &IDA_PBC,
        ControllerKind::LosPid => &LOS_PID,
    }
}

/// The value a parameter file holds for `v`: MAVLink's REAL32, read back
/// as `usv sim --params` reads it (f64 of the shortest text of the f32), so
/// the gains flown here are the gains the file gives.
pub fn as_written(v: f64) -> f64 {
    format!("{}", v as f32).parse().unwrap_or(v)
}

/// The knob values at coordinates `x` around the shipped values `shipped`
/// (one per knob), as written to the file.
pub fn values(knobs: &[Knob], shipped: &[f64], x: &[f64]) -> Vec<f64> {
    knobs
        .iter()
        .zip(shipped)
        .zip(x)
        .map(|((k, g0), x)| {
            as_written(match k.scale {
                Scale::Log(s) => g0 * (s * x).exp(),
                Scale::Lin(s) => g0 + s * x,
            })
        })
        .collect()
}

/// The shipped value of each knob in `p`.
pub fn shipped(knobs: &[Knob], p: &Params) -> Vec<f64> {
    knobs
        .iter()
        .map(|k| p.get(k.names[0]).expect("knob names are table names"))
        .collect()
}

/// `p` with every knob set to its value, each through the table's range
/// check; the error names the parameter.
pub fn set(knobs: &[Knob], values: &[f64], p: &Params) -> Result<Params, String> {
    let mut p = p.clone();
    for (k, v) in knobs.iter().zip(values) {
        for n in k.names {
            p.set_in_range(n, *v).map_err(|e| e.to_string())?;
        }
    }
    Ok(p)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_knob_names_table_parameters_and_zero_is_the_shipped_set() {
        let p = Params::default();
        for c in [ControllerKind::IdaPbc, ControllerKind::LosPid] {
            let k = of(c);
            let g0 = shipped(k, &p);
            let v = values(k, &g0, &vec![0.0; k.len()]);
            let q = set(k, &v, &p).unwrap();
            for (k, v) in k.iter().zip(&v) {
                for n in k.names {
                    assert_eq!(q.get(n), Some(*v), "{n}");
                }
            }
        }
    }

    #[test]
    fn out_of_range_is_refused_naming_the_parameter_and_signs_never_flip() {
        let p = Params::default();
        let g0 = shipped(&IDA_PBC, &p);
        let mut x = vec![0.0; IDA_PBC.len()];
        x[0] = 40.0; // Kd x e^12: far above its 50 /s ceiling
        let e = set(&IDA_PBC, &values(&IDA_PBC, &g0, &x), &p).unwrap_err();
        assert!(e.contains("IDA_KD1"), "{e}");
        x[0] = 0.0;
        x[1] = -30.0;
        let v = values(&IDA_PBC, &g0, &x);
        assert!(v[1] < 0.0, "S22_u stays negative: {}", v[1]);
    }

    #[test]
    fn as_written_is_what_the_file_reads_back() {
        for v in [1.234_567_891_f64, -25.0, 0.1, 1e-3 / 3.0] {
            let w = as_written(v);
            let text = format!("{}", w as f32);
            assert_eq!(text.parse::<f64>().unwrap(), w);
            assert_eq!(as_written(w), w);
        }
    }
}
