//! Meta-training data (SPEC §2). N tasks with Θ drawn from the training ranges; per task,
//! episodes from reset under a fresh uniform random input at every step, until the episode
//! length or the data-collection stop; episodes shorter than H states are dropped. Every
//! start j of an episode gives a window of H consecutive states (stride 1). Episodes are
//! stored, not windows: a window is the index of its first state row. Training, validation
//! and test windows come from separate episodes. Normalization: per-dimension mean and std
//! over all training windows (std below 1e-6 becomes 1).

use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;

use crate::error::{Cancel, MakoError, Result};
use crate::plant::{Plant, PlantConfig, System};
use crate::rng::Rng;

pub const WINDOW: usize = 16;

#[derive(Clone, Debug)]
pub struct DatasetConfig {
    pub num_tasks: usize,
    pub train_windows: usize,
    pub val_windows: usize,
    pub test_windows: usize,
    pub seed: u64,
    /// Process noise during data collection (on by default, as in simulation).
    pub noise: bool,
    pub plant: PlantConfig,
    /// Explicit task parameters (num_tasks × 2); None draws them from the training ranges.
    pub task_params: Option<Vec<[f64; 2]>>,
}

impl DatasetConfig {
    pub fn for_system(system: System) -> Self {
        DatasetConfig {
            num_tasks: system.info().num_tasks,
            train_windows: 50_000,
            val_windows: 5_000,
            test_windows: 5_000,
            seed: 0,
            noise: true,
            plant: PlantConfig::default(),
            task_params: None,
        }
    }
}

pub const SPLIT_TRAIN: u8 = 0;
pub const SPLIT_VAL: u8 = 1;
pub const SPLIT_TEST: u8 = 2;

/// Episodes of all tasks, concatenated; see docs/dataset_format.md.
#[derive(Clone, Debug, Default)]
pub struct Dataset {
    pub n: usize,
    pub m: usize,
    pub task_params: Vec<f64>,
    /// (S, n) row-major states of all episodes.
    pub x: Vec<f64>,
    /// (S, m) inputs: row r is the input applied at state r; the last row of each episode is 0.
    pub u: Vec<f64>,
    /// (E + 1) row offsets of the episodes.
    pub episode_start: Vec<i64>,
    pub episode_task: Vec<i32>,
    pub episode_split: Vec<u8>,
    /// Window start rows and their task, per split.
    pub windows: [Vec<i64>; 3],
    pub window_task: [Vec<i32>; 3],
    pub x_mean: Vec<f64>,
    pub x_std: Vec<f64>,
    pub u_mean: Vec<f64>,
    pub u_std: Vec<f64>,
}

struct TaskData {
    x: Vec<f64>,
    u: Vec<f64>,
    episodes: Vec<(usize, usize, u8)>, // (start row, length, split) within the task
    windows: [Vec<usize>; 3],
}

fn collect_task(
    system: System,
    params: [f64; 2],
    cfg: &DatasetConfig,
    task: usize,
    bar: &ProgressBar,
    cancel: &Cancel,
) -> Result<TaskData> {
    let spec = system.info();
    let (n, m) = (spec.n, spec.m);
    let plant_cfg = PlantConfig { noise: cfg.noise, seed: cfg.seed ^ 0xA5A5, ..cfg.plant.clone() };
    let mut plant = Plant::new(system, Some(&params), plant_cfg)?;
    plant.reseed(Rng::derive(cfg.seed, 2 * task as u64 + 1).next_u64());
    let mut rng = Rng::derive(cfg.seed, 2 * task as u64);
    let targets = [cfg.train_windows, cfg.val_windows, cfg.test_windows];
    let mut out = TaskData { x: Vec::new(), u: Vec::new(), episodes: Vec::new(), windows: Default::default() };
    let mut xk = vec![0.0; n];
    let max_attempts = 1000 + 100 * targets.iter().sum::<usize>();
    let mut attempts = 0;
    for (split, &target) in targets.iter().enumerate() {
        while out.windows[split].len() < target {
            attempts += 1;
            if attempts > max_attempts {
                return Err(MakoError::InvalidConfig {
                    what: "dataset".into(),
                    reason: format!("task {task}: episodes keep ending before {WINDOW} states"),
                });
            }
            cancel.check()?;
            let start = out.x.len() / n;
            system.sample_initial_state(&mut rng, &mut xk);
            let input = |_k: usize, u: &mut [f64]| {
                for (i, ui) in u.iter_mut().enumerate() {
                    *ui = rng.uniform_range(spec.u_low[i], spec.u_high[i]);
                }
                Ok(())
            };
            let step = |_k: usize, x: &[f64], u: &[f64], xn: &mut [f64]| {
                plant.step_into(x, u, xn);
                Ok(plant.data_stop(xn) || xn.iter().any(|v| !v.is_finite()))
            };
            let len = episode(&xk, m, spec.episode_len, input, step, &mut out.x, &mut out.u)?;
            out.u.extend(std::iter::repeat_n(0.0, m));
            if len < WINDOW || out.x[start * n..].iter().any(|v| !v.is_finite()) {
                out.x.truncate(start * n);
                out.u.truncate(start * m);
                continue;
            }
            let avail = len - WINDOW + 1;
            let take = avail.min(target - out.windows[split].len());
            out.windows[split].extend((0..take).map(|j| start + j));
            out.episodes.push((start, len, split as u8));
            bar.inc(take as u64);
        }
    }
    Ok(out)
}

/// One episode of data collection (SPEC §2), the loop of the shipped plants' data and of a
/// user's plant (`closed_loop::collect_episode`): from `x0`, at most `steps` steps; at step
/// k, `input(k, u)` gives the input, then `step(k, x, u, x_next)` the reached state and
/// whether the episode ends there. Appends the states (x0 and every reached state) to `xs`
/// and the inputs applied to `us` (one row fewer than the states); returns the number of
/// states. An error of either callback ends the episode and is returned (what was appended
/// stays; the caller truncates).
pub fn episode(
    x0: &[f64],
    m: usize,
    steps: usize,
    mut input: impl FnMut(usize, &mut [f64]) -> Result<()>,
    mut step: impl FnMut(usize, &[f64], &[f64], &mut [f64]) -> Result<bool>,
    xs: &mut Vec<f64>,
    us: &mut Vec<f64>,
) -> Result<usize> {
    let mut x = x0.to_vec();
    let mut xn = vec![0.0; x0.len()];
    let mut u = vec![0.0; m];
    xs.extend_from_slice(x0);
    let mut len = 1;
    for k in 0..steps {
        input(k, &mut u)?;
        let end = step(k, &x, &u, &mut xn)?;
        us.extend_from_slice(&u);
        xs.extend_from_slice(&xn);
        len += 1;
        std::mem::swap(&mut x, &mut xn);
        if end {
            break;
        }
    }
    Ok(len)
}

/// Per-dimension mean and std over all elements of the windows (each state counted once
/// per window that contains it; inputs likewise over the H−1 inputs of each window).
fn window_stats(data: &[f64], dim: usize, starts: &[i64], span: usize, rows: usize) -> (Vec<f64>, Vec<f64>) {
    // multiplicity of each row = number of windows covering it (difference array)
    let mut diff = vec![0i64; rows + 1];
    for &s in starts {
        diff[s as usize] += 1;
        diff[s as usize + span] -= 1;
    }
    let mut sum = vec![0.0; dim];
    let mut cnt = 0.0;
    let mut mult = 0i64;
    let mut weights = vec![0.0; rows];
    for r in 0..rows {
        mult += diff[r];
        weights[r] = mult as f64;
        if mult > 0 {
            cnt += mult as f64;
            for d in 0..dim {
                sum[d] += mult as f64 * data[r * dim + d];
            }
        }
    }
    let mean: Vec<f64> = sum.iter().map(|s| s / cnt.max(1.0)).collect();
    let mut var = vec![0.0; dim];
    for r in 0..rows {
        if weights[r] > 0.0 {
            for d in 0..dim {
                var[d] += weights[r] * (data[r * dim + d] - mean[d]).powi(2);
            }
        }
    }
    let std = var.iter().map(|v| (v / cnt.max(1.0)).sqrt()).map(|s| if s < 1e-6 { 1.0 } else { s }).collect();
    (mean, std)
}

pub fn generate(system: System, cfg: &DatasetConfig, progress: bool) -> Result<Dataset> {
    generate_cancellable(system, cfg, progress, &Cancel::new())
}

/// Bytes a dataset of this configuration needs while it is built and handed over (stored
/// states and inputs, the window index, and one copy on the way out), a slight over-estimate.
pub fn estimated_bytes(n: usize, m: usize, cfg: &DatasetConfig) -> f64 {
    let windows = (cfg.train_windows as f64 + cfg.val_windows as f64 + cfg.test_windows as f64) * cfg.num_tasks as f64;
    // Windows overlap in 15 of 16 states: about one stored state (n + m values) per window.
    windows * ((n + m) as f64 * 8.0 + 8.0) * 2.5
}

/// Available memory (Linux /proc/meminfo MemAvailable), if known.
fn available_bytes() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024.0)
}

/// `generate` with a cancellation token (checked before every episode). The memory the
/// dataset needs is checked against the available memory before anything is allocated.
pub fn generate_cancellable(system: System, cfg: &DatasetConfig, progress: bool, cancel: &Cancel) -> Result<Dataset> {
    if cfg.num_tasks == 0 || cfg.train_windows == 0 {
        return Err(MakoError::InvalidConfig { what: "dataset".into(), reason: "num_tasks and train_windows must be positive".into() });
    }
    let spec = system.info();
    let (n, m) = (spec.n, spec.m);
    let need = estimated_bytes(n, m, cfg);
    if let Some(avail) = available_bytes() {
        if need > avail {
            return Err(MakoError::InvalidConfig {
                what: "dataset".into(),
                reason: format!(
                    "{} tasks × {} windows would need about {:.1} GiB of memory, {:.1} GiB are available",
                    cfg.num_tasks,
                    cfg.train_windows + cfg.val_windows + cfg.test_windows,
                    need / 1024f64.powi(3),
                    avail / 1024f64.powi(3)
                ),
            });
        }
    }
    let params: Vec<[f64; 2]> = match &cfg.task_params {
        Some(p) => {
            if p.len() != cfg.num_tasks {
                return Err(MakoError::Shape {
                    what: "task_params".into(),
                    expected: format!("({}, 2)", cfg.num_tasks),
                    got: format!("({}, 2)", p.len()),
                });
            }
            for q in p {
                system.validate_params(q)?;
            }
            p.clone()
        }
        None => {
            let mut rng = Rng::new(cfg.seed);
            (0..cfg.num_tasks)
                .map(|_| {
                    let v = system.sample_params(&mut rng);
                    [v[0], v[1]]
                })
                .collect()
        }
    };
    let total = (cfg.train_windows + cfg.val_windows + cfg.test_windows) * cfg.num_tasks;
    let bar = if progress { ProgressBar::new(total as u64) } else { ProgressBar::hidden() };
    bar.set_style(
        ProgressStyle::with_template("{msg} [{bar:30}] {human_pos}/{human_len} windows ({per_sec}, eta {eta})")
            .unwrap()
            .progress_chars("=> "),
    );
    bar.set_message(format!("{} dataset", spec.name));
    let tasks: Vec<Result<TaskData>> = params.par_iter().enumerate().map(|(i, p)| collect_task(system, *p, cfg, i, &bar, cancel)).collect();
    bar.finish_and_clear();

    let mut ds = Dataset { n, m, ..Default::default() };
    ds.task_params = params.iter().flat_map(|p| p.iter().copied()).collect();
    ds.episode_start.push(0);
    for (task, td) in tasks.into_iter().enumerate() {
        let td = td?;
        let base = (ds.x.len() / n) as i64;
        for &(start, len, split) in &td.episodes {
            let end = ds.episode_start.last().copied().unwrap() + len as i64;
            debug_assert_eq!(base + start as i64, *ds.episode_start.last().unwrap());
            ds.episode_start.push(end);
            ds.episode_task.push(task as i32);
            ds.episode_split.push(split);
        }
        for s in 0..3 {
            ds.windows[s].extend(td.windows[s].iter().map(|&w| base + w as i64));
            ds.window_task[s].extend(std::iter::repeat_n(task as i32, td.windows[s].len()));
        }
        ds.x.extend_from_slice(&td.x);
        ds.u.extend_from_slice(&td.u);
    }
    normalize(&mut ds);
    Ok(ds)
}

/// Normalization of SPEC §2 over the training windows.
fn normalize(ds: &mut Dataset) {
    let rows = ds.x.len() / ds.n;
    let (xm, xs) = window_stats(&ds.x, ds.n, &ds.windows[0], WINDOW, rows);
    let (um, us) = window_stats(&ds.u, ds.m, &ds.windows[0], WINDOW - 1, rows);
    ds.x_mean = xm;
    ds.x_std = xs;
    ds.u_mean = um;
    ds.u_std = us;
}

/// Episodes collected elsewhere (a user's simulator, logged trajectories), indexed as the
/// shipped data are: each episode `e` (rows `episode_start[e]..episode_start[e+1]` of `x`
/// and `u`, `u`'s last row unused) gives `take[e]` windows from its first state on (all
/// its windows when `take` is `None`), in the split `episode_split[e]`; then the
/// normalization over the training windows. `task_params` is not touched here (N × p,
/// any p). Every episode must hold at least one window and only finite values.
pub fn index_episodes(
    n: usize,
    m: usize,
    x: Vec<f64>,
    u: Vec<f64>,
    episode_start: Vec<i64>,
    episode_task: Vec<i32>,
    episode_split: Vec<u8>,
    take: Option<&[usize]>,
) -> Result<Dataset> {
    let shape = |what: &str, expected: String, got: String| MakoError::Shape { what: what.into(), expected, got };
    if n == 0 || m == 0 {
        return Err(MakoError::InvalidConfig { what: "dataset".into(), reason: format!("n = {n} and m = {m} must be >= 1") });
    }
    let e_count = episode_task.len();
    if e_count == 0 {
        return Err(MakoError::InvalidConfig { what: "dataset".into(), reason: "no episodes".into() });
    }
    if episode_start.len() != e_count + 1 || episode_split.len() != e_count || take.is_some_and(|t| t.len() != e_count) {
        return Err(shape(
            "episode index",
            format!("episode_start ({},), episode_split and take ({e_count},)", e_count + 1),
            format!("({},), ({},), {:?}", episode_start.len(), episode_split.len(), take.map(|t| t.len())),
        ));
    }
    let rows = x.len() / n;
    if x.len() != rows * n || u.len() != rows * m {
        return Err(shape("x, u", format!("(S, {n}) and (S, {m})"), format!("{} and {} values", x.len(), u.len())));
    }
    if episode_start[0] != 0 || episode_start[e_count] != rows as i64 {
        return Err(shape(
            "episode_start",
            format!("from 0 to {rows}"),
            format!("from {} to {}", episode_start[0], episode_start[e_count]),
        ));
    }
    let mut ds = Dataset { n, m, ..Default::default() };
    for e in 0..e_count {
        let (a, b) = (episode_start[e], episode_start[e + 1]);
        let len = b - a;
        if len < WINDOW as i64 {
            return Err(MakoError::InvalidConfig {
                what: format!("episode {e}"),
                reason: format!("has {len} states, fewer than one window ({WINDOW} states)"),
            });
        }
        let (a, b) = (a as usize, b as usize);
        if let Some(i) = x[a * n..b * n].iter().position(|v| !v.is_finite()) {
            return Err(MakoError::NonFinite { what: format!("episode {e} states (row {})", i / n), index: i % n });
        }
        if let Some(i) = u[a * m..(b - 1) * m].iter().position(|v| !v.is_finite()) {
            return Err(MakoError::NonFinite { what: format!("episode {e} inputs (row {})", i / m), index: i % m });
        }
        let split = episode_split[e] as usize;
        if split > 2 {
            return Err(MakoError::InvalidConfig { what: format!("episode {e}"), reason: format!("split {split} is not 0, 1 or 2") });
        }
        if episode_task[e] < 0 {
            return Err(MakoError::InvalidConfig { what: format!("episode {e}"), reason: format!("task {} is negative", episode_task[e]) });
        }
        let avail = len as usize - WINDOW + 1;
        let k = take.map_or(avail, |t| t[e]);
        if k > avail {
            return Err(MakoError::InvalidConfig { what: format!("episode {e}"), reason: format!("take {k} exceeds its {avail} windows") });
        }
        ds.windows[split].extend((0..k).map(|j| (a + j) as i64));
        ds.window_task[split].extend(std::iter::repeat_n(episode_task[e], k));
    }
    if ds.windows[0].is_empty() {
        return Err(MakoError::InvalidConfig { what: "dataset".into(), reason: "no training windows (no episode in split 0)".into() });
    }
    ds.x = x;
    ds.u = u;
    // The last input row of each episode is never used; it is stored as 0 (as generated).
    for &end in &episode_start[1..] {
        let r = end as usize - 1;
        ds.u[r * m..(r + 1) * m].fill(0.0);
    }
    ds.episode_start = episode_start;
    ds.episode_task = episode_task;
    ds.episode_split = episode_split;
    normalize(&mut ds);
    Ok(ds)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small(system: System) -> DatasetConfig {
        DatasetConfig { num_tasks: 3, train_windows: 500, val_windows: 50, test_windows: 50, ..DatasetConfig::for_system(system) }
    }

    #[test]
    fn indexing_reproduces_generation() {
        let ds = generate(System::Grn, &small(System::Grn), false).unwrap();
        let e = ds.episode_task.len();
        let take: Vec<usize> = (0..e)
            .map(|i| {
                let (a, b) = (ds.episode_start[i], ds.episode_start[i + 1]);
                let s = ds.episode_split[i] as usize;
                ds.windows[s].iter().filter(|&&w| w >= a && w < b).count()
            })
            .collect();
        let re = index_episodes(
            ds.n,
            ds.m,
            ds.x.clone(),
            ds.u.clone(),
            ds.episode_start.clone(),
            ds.episode_task.clone(),
            ds.episode_split.clone(),
            Some(&take),
        )
        .unwrap();
        assert_eq!(re.windows, ds.windows);
        assert_eq!(re.window_task, ds.window_task);
        assert_eq!((re.x_mean.clone(), re.x_std.clone()), (ds.x_mean.clone(), ds.x_std.clone()));
        assert_eq!((re.u_mean.clone(), re.u_std.clone()), (ds.u_mean.clone(), ds.u_std.clone()));
        assert_eq!(re.u, ds.u);
        let short = index_episodes(2, 1, vec![0.0; 20], vec![0.0; 10], vec![0, 10], vec![0], vec![0], None);
        assert!(short.unwrap_err().to_string().contains("episode 0"));
    }

    #[test]
    fn counts_and_splits() {
        for system in System::ALL {
            let ds = generate(system, &small(system), false).unwrap();
            assert_eq!(ds.windows[0].len(), 1500);
            assert_eq!(ds.windows[1].len(), 150);
            assert_eq!(ds.windows[2].len(), 150);
            let rows = ds.x.len() / ds.n;
            assert_eq!(*ds.episode_start.last().unwrap() as usize, rows);
            // every window lies inside one episode of its split and task
            for s in 0..3 {
                for (&w, &t) in ds.windows[s].iter().zip(&ds.window_task[s]) {
                    let e = ds.episode_start.partition_point(|&st| st <= w) - 1;
                    assert!(w + WINDOW as i64 <= ds.episode_start[e + 1]);
                    assert_eq!(ds.episode_split[e] as usize, s);
                    assert_eq!(ds.episode_task[e], t);
                }
            }
            assert!(ds.x.iter().all(|v| v.is_finite()));
            assert!(ds.x_std.iter().all(|&s| s > 0.0));
        }
    }

    #[test]
    fn reproducible_and_seed_dependent() {
        let cfg = small(System::Grn);
        let a = generate(System::Grn, &cfg, false).unwrap();
        let b = generate(System::Grn, &cfg, false).unwrap();
        assert_eq!(a.x, b.x);
        let c = generate(System::Grn, &DatasetConfig { seed: 1, ..cfg }, false).unwrap();
        assert_ne!(a.x, c.x);
    }

    #[test]
    fn params_in_training_range() {
        let ds = generate(System::Cartpole, &small(System::Cartpole), false).unwrap();
        for p in ds.task_params.chunks(2) {
            assert!(System::Cartpole.in_training_range(p));
        }
    }
}
