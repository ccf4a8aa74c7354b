//! Tests of `fpmem::data`: episodes, the ExORL `.npz` files, datasets and the window sampler.

use burn::backend::NdArray;
use fpmem::Error;
use fpmem::data::npz::{episode_file_name, parse_episode_file_name, utc_stamp};
use fpmem::data::{
    Dataset, DatasetInfo, Episode, EpisodeBuilder, EpisodeParts, EpisodeWeighting, FrameStack,
    FutureGoals, Padding, SamplerConfig, TransitionRange, WindowBatch, WindowSampler,
};
use fpmem::envs::{ActionSpace, EnvSpec, ObservationSpace};
use ndarray::{Array1, Array2};
use ndarray_npy::NpzWriter;
use std::fs;
use std::path::{Path, PathBuf};
use std::time::{Duration, UNIX_EPOCH};

const GAMMA: f32 = 0.98;

/// A fresh, empty scratch directory for one test.
fn scratch(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join("fpmem-data-tests")
        .join(name);
    let _ = fs::remove_dir_all(&dir);
    fs::create_dir_all(&dir).unwrap();
    dir
}

fn hex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

/// An episode of `t` transitions with observation row k = `[10k + 1, 10k + 2, ...]`, action row
/// j = `[100j, 100j + 1, ...]` (row 0 zero), reward j/1000, physics row k = `[k/3, k/7, ...]`.
fn episode(t: usize, obs_dim: usize, action_dim: usize, state_dim: usize, term: bool) -> Episode {
    let rows = t + 1;
    let observations = (0..rows)
        .flat_map(|k| (0..obs_dim).map(move |c| (10 * k + c + 1) as f32))
        .collect();
    let actions = (0..rows)
        .flat_map(|j| (0..action_dim).map(move |c| if j == 0 { 0.0 } else { (100 * j + c) as f32 }))
        .collect();
    let rewards = (0..rows).map(|j| j as f32 / 1000.0).collect();
    let mut discounts = vec![1.0; rows];
    if term {
        discounts[t] = 0.0;
    }
    let states = (0..rows)
        .flat_map(|k| (0..state_dim).map(move |c| k as f64 / (3.0 + 4.0 * c as f64)))
        .collect();
    Episode::new(EpisodeParts {
        obs_dim,
        action_dim,
        state_dim,
        observations,
        actions,
        rewards,
        discounts,
        states,
    })
    .unwrap()
}

/// Writes an `.npz` with arbitrary arrays (for the error paths).
fn write_raw(path: &Path, f: impl FnOnce(&mut NpzWriter<fs::File>)) {
    let mut npz = NpzWriter::new_compressed(fs::File::create(path).unwrap());
    f(&mut npz);
    npz.finish().unwrap();
}

/// The standard arrays of a 3-transition episode; `skip` leaves one out.
fn standard_arrays(npz: &mut NpzWriter<fs::File>, skip: &str) {
    let f32s = |rows, cols, v| Array2::<f32>::from_elem((rows, cols), v);
    for (key, arr) in [
        ("observation", f32s(4, 2, 0.0)),
        ("action", f32s(4, 1, 0.0)),
        ("reward", f32s(4, 1, 0.0)),
        ("discount", f32s(4, 1, 1.0)),
    ] {
        if key != skip {
            npz.add_array(key, &arr).unwrap();
        }
    }
    if skip != "physics" {
        npz.add_array("physics", &Array2::<f64>::zeros((4, 3)))
            .unwrap();
    }
}

fn file_error(err: Error) -> (PathBuf, String) {
    match err {
        Error::BadDatasetFile { path, reason } => (path, reason),
        other => panic!("expected BadDatasetFile, got {other:?}"),
    }
}

// ------------------------------------------------------------------------------------------
// Episodes and npz files

#[test]
fn npz_round_trip_is_exact() {
    let dir = scratch("round_trip");
    let ep = episode(7, 3, 2, 4, true);
    let path = dir.join("20240101T000000_0_7.npz");
    ep.write_npz(&path).unwrap();
    let back = Episode::read_npz(&path).unwrap();
    assert_eq!(back, ep);
    // f64 physics survive bit for bit (1/3, 1/7, ... are not representable in f32).
    assert_eq!(back.state(2)[0], 2.0 / 3.0);
    assert_eq!(back.state(5)[1], 5.0 / 7.0);
    assert!(back.terminated());
    // State width 0 (no physics) also round-trips.
    let ep0 = episode(2, 1, 1, 0, false);
    ep0.write_npz(&path).unwrap();
    assert_eq!(Episode::read_npz(&path).unwrap(), ep0);
}

#[test]
fn written_file_has_exorl_keys_shapes_and_dtypes() {
    let dir = scratch("exorl_layout");
    let path = dir.join("x_0_5.npz");
    episode(5, 3, 2, 4, false).write_npz(&path).unwrap();
    let mut npz = ndarray_npy::NpzReader::new(fs::File::open(&path).unwrap()).unwrap();
    let mut names = npz.names().unwrap();
    names.sort();
    assert_eq!(
        names,
        ["action", "discount", "observation", "physics", "reward"]
    );
    let r: Array2<f32> = npz.by_name("reward").unwrap();
    assert_eq!(r.shape(), [6, 1]);
    let d: Array2<f32> = npz.by_name("discount").unwrap();
    assert_eq!(d.shape(), [6, 1]);
    let o: Array2<f32> = npz.by_name("observation").unwrap();
    assert_eq!(o.shape(), [6, 3]);
    let p: Array2<f64> = npz.by_name("physics").unwrap();
    assert_eq!(p.shape(), [6, 4]);
    // Deflated, like np.savez_compressed.
    let mut zip = zip::ZipArchive::new(fs::File::open(&path).unwrap()).unwrap();
    for i in 0..zip.len() {
        assert_eq!(
            zip.by_index(i).unwrap().compression(),
            zip::CompressionMethod::Deflated
        );
    }
}

fn check_numpy_fixture(ep: &Episode) {
    assert_eq!(
        (
            ep.transitions(),
            ep.obs_dim(),
            ep.action_dim(),
            ep.state_dim()
        ),
        (3, 2, 1, 3)
    );
    let obs: Vec<f32> = (0..8).map(|i| i as f32 * 0.5).collect();
    assert_eq!(ep.observations(), obs.as_slice());
    assert_eq!(ep.actions(), &[0.0, 1.0, 0.0, 1.0]);
    assert_eq!(ep.rewards(), &[0.0, 0.1, 0.2, -1.0]);
    assert_eq!(ep.discounts(), &[1.0, 1.0, 1.0, 0.0]);
    let phy: Vec<f64> = (0..12).map(|i| i as f64 / 3.0).collect();
    assert_eq!(ep.states(), phy.as_slice());
}

#[test]
fn reads_numpy_savez_compressed_with_column_rewards() {
    let dir = scratch("numpy_compressed");
    let path = dir.join("20240101T000000_0_3.npz");
    fs::write(&path, hex(NUMPY_COMPRESSED_HEX)).unwrap();
    check_numpy_fixture(&Episode::read_npz(&path).unwrap());
}

#[test]
fn reads_numpy_savez_stored_with_flat_rewards() {
    let dir = scratch("numpy_stored");
    let path = dir.join("20240101T000000_0_3.npz");
    fs::write(&path, hex(NUMPY_STORED_HEX)).unwrap();
    check_numpy_fixture(&Episode::read_npz(&path).unwrap());
}

#[test]
fn reads_flat_and_column_reward_shapes() {
    let dir = scratch("reward_shapes");
    for (name, flat) in [("flat_0_3.npz", true), ("col_0_3.npz", false)] {
        let path = dir.join(name);
        write_raw(&path, |npz| {
            npz.add_array("observation", &Array2::<f32>::zeros((4, 2)))
                .unwrap();
            npz.add_array("action", &Array2::<f32>::zeros((4, 1)))
                .unwrap();
            npz.add_array("physics", &Array2::<f64>::zeros((4, 1)))
                .unwrap();
            let r = Array1::from(vec![0.0f32, 1.0, 2.0, 3.0]);
            let d = Array1::from(vec![1.0f32, 1.0, 1.0, 0.0]);
            if flat {
                npz.add_array("reward", &r).unwrap();
                npz.add_array("discount", &d).unwrap();
            } else {
                npz.add_array("reward", &r.insert_axis(ndarray::Axis(1)))
                    .unwrap();
                npz.add_array("discount", &d.insert_axis(ndarray::Axis(1)))
                    .unwrap();
            }
        });
        let ep = Episode::read_npz(&path).unwrap();
        assert_eq!(ep.rewards(), &[0.0, 1.0, 2.0, 3.0], "{name}");
        assert_eq!(ep.discounts(), &[1.0, 1.0, 1.0, 0.0], "{name}");
    }
}

#[test]
fn error_missing_key_names_file_and_key() {
    let dir = scratch("missing_key");
    for key in ["observation", "action", "reward", "discount", "physics"] {
        let path = dir.join(format!("x_0_{key}.npz"));
        write_raw(&path, |npz| standard_arrays(npz, key));
        let (p, reason) = file_error(Episode::read_npz(&path).unwrap_err());
        assert_eq!(p, path);
        assert!(
            reason.contains("missing key") && reason.contains(&format!("`{key}`")),
            "{reason}"
        );
    }
    // Through the loader too: the bad file is named.
    let err = Dataset::load(&dir).unwrap_err();
    assert!(err.to_string().contains("x_0_"), "{err}");
}

#[test]
fn error_wrong_dtype() {
    let dir = scratch("wrong_dtype");
    let path = dir.join("obs64_0_3.npz");
    write_raw(&path, |npz| {
        npz.add_array("observation", &Array2::<f64>::zeros((4, 2)))
            .unwrap();
        npz.add_array("action", &Array2::<f32>::zeros((4, 1)))
            .unwrap();
        npz.add_array("reward", &Array2::<f32>::zeros((4, 1)))
            .unwrap();
        npz.add_array("discount", &Array2::<f32>::ones((4, 1)))
            .unwrap();
        npz.add_array("physics", &Array2::<f64>::zeros((4, 1)))
            .unwrap();
    });
    let (p, reason) = file_error(Episode::read_npz(&path).unwrap_err());
    assert_eq!(p, path);
    assert!(
        reason.contains("`observation`") && reason.contains("dtype"),
        "{reason}"
    );
    assert!(
        reason.contains("<f8") && reason.contains("float32"),
        "{reason}"
    );

    let path = dir.join("phys32_0_3.npz");
    write_raw(&path, |npz| {
        npz.add_array("observation", &Array2::<f32>::zeros((4, 2)))
            .unwrap();
        npz.add_array("action", &Array2::<f32>::zeros((4, 1)))
            .unwrap();
        npz.add_array("reward", &Array2::<f32>::zeros((4, 1)))
            .unwrap();
        npz.add_array("discount", &Array2::<f32>::ones((4, 1)))
            .unwrap();
        npz.add_array("physics", &Array2::<f32>::zeros((4, 1)))
            .unwrap();
    });
    let (_, reason) = file_error(Episode::read_npz(&path).unwrap_err());
    assert!(
        reason.contains("`physics`") && reason.contains("float64"),
        "{reason}"
    );
}

#[test]
fn error_mismatched_lengths() {
    let dir = scratch("mismatched");
    let path = dir.join("x_0_3.npz");
    write_raw(&path, |npz| {
        npz.add_array("observation", &Array2::<f32>::zeros((4, 2)))
            .unwrap();
        npz.add_array("action", &Array2::<f32>::zeros((3, 1)))
            .unwrap();
        npz.add_array("reward", &Array2::<f32>::zeros((4, 1)))
            .unwrap();
        npz.add_array("discount", &Array2::<f32>::ones((4, 1)))
            .unwrap();
        npz.add_array("physics", &Array2::<f64>::zeros((4, 1)))
            .unwrap();
    });
    let (p, reason) = file_error(Dataset::load(&dir).unwrap_err());
    assert_eq!(p, path);
    assert!(
        reason.contains("mismatched lengths") && reason.contains("`action` has 3 rows"),
        "{reason}"
    );

    // A reward with two columns is also refused.
    write_raw(&path, |npz| {
        npz.add_array("observation", &Array2::<f32>::zeros((4, 2)))
            .unwrap();
        npz.add_array("action", &Array2::<f32>::zeros((4, 1)))
            .unwrap();
        npz.add_array("reward", &Array2::<f32>::zeros((4, 2)))
            .unwrap();
        npz.add_array("discount", &Array2::<f32>::ones((4, 1)))
            .unwrap();
        npz.add_array("physics", &Array2::<f64>::zeros((4, 1)))
            .unwrap();
    });
    let (_, reason) = file_error(Episode::read_npz(&path).unwrap_err());
    assert!(reason.contains("`reward` has 2 columns"), "{reason}");
}

#[test]
fn error_truncated_or_corrupt_zip() {
    let dir = scratch("truncated");
    let good = dir.join("good_0_40.npz");
    episode(40, 3, 2, 4, false).write_npz(&good).unwrap();
    let bytes = fs::read(&good).unwrap();
    fs::remove_file(&good).unwrap();
    let cases: Vec<(&str, Vec<u8>)> = vec![
        ("half", bytes[..bytes.len() / 2].to_vec()),
        ("tail_cut", bytes[..bytes.len() - 10].to_vec()),
        ("empty", Vec::new()),
        ("garbage", b"this is not a zip file at all".repeat(10)),
        ("flipped", {
            // Corrupt the compressed data of the first entry (header is 30 + name + extra bytes).
            let mut b = bytes.clone();
            for x in &mut b[120..200] {
                *x ^= 0x5a;
            }
            b
        }),
    ];
    for (name, content) in cases {
        let path = dir.join(format!("{name}_0_40.npz"));
        fs::write(&path, content).unwrap();
        let (p, reason) = file_error(Episode::read_npz(&path).unwrap_err());
        assert_eq!(p, path, "{name}");
        assert!(
            reason.contains("truncated or corrupt") || reason.contains("cannot be read"),
            "{name}: {reason}"
        );
        fs::remove_file(&path).unwrap();
    }
}

#[test]
fn error_empty_directory() {
    let dir = scratch("empty");
    fs::create_dir_all(dir.join("walker/rnd/buffer")).unwrap();
    fs::write(dir.join("walker/rnd/readme.txt"), "not an episode").unwrap();
    match Dataset::load(&dir).unwrap_err() {
        Error::BadDataset { path, reason } => {
            assert_eq!(path, dir);
            assert!(reason.contains("no episode files"), "{reason}");
        }
        other => panic!("expected BadDataset, got {other:?}"),
    }
    // A directory that does not exist is an I/O error naming it.
    let missing = dir.join("nope");
    match Dataset::load(&missing).unwrap_err() {
        Error::Io { path, .. } => assert_eq!(path, missing),
        other => panic!("expected Io, got {other:?}"),
    }
}

#[test]
fn error_inconsistent_widths_names_the_file() {
    let dir = scratch("widths");
    let buf = Dataset::buffer_dir(&dir, "env", "rnd");
    fs::create_dir_all(&buf).unwrap();
    episode(3, 2, 1, 1, false)
        .write_npz(buf.join("s_0_3.npz"))
        .unwrap();
    episode(3, 2, 1, 1, false)
        .write_npz(buf.join("s_1_3.npz"))
        .unwrap();
    episode(3, 3, 1, 1, false)
        .write_npz(buf.join("s_2_3.npz"))
        .unwrap();
    let (p, reason) = file_error(Dataset::load(&dir).unwrap_err());
    assert_eq!(p, buf.join("s_2_3.npz"));
    assert!(
        reason.contains("inconsistent widths") && reason.contains("observation width 3"),
        "{reason}"
    );
    assert!(reason.contains("s_0_3.npz"), "{reason}");
    fs::remove_file(buf.join("s_2_3.npz")).unwrap();
    episode(3, 2, 1, 5, false)
        .write_npz(buf.join("s_2_3.npz"))
        .unwrap();
    let (_, reason) = file_error(Dataset::load(&dir).unwrap_err());
    assert!(reason.contains("physics"), "{reason}");
    // In memory as well.
    let err = Dataset::from_episodes(vec![episode(2, 2, 1, 1, false), episode(2, 2, 2, 1, false)])
        .unwrap_err();
    assert!(err.to_string().contains("inconsistent widths"), "{err}");
}

#[test]
fn atomic_write_replaces_and_leaves_no_temp_file() {
    let dir = scratch("atomic");
    let path = dir.join("20240101T000000_0_3.npz");
    let a = episode(3, 2, 1, 1, false);
    let b = episode(5, 2, 1, 1, true);
    a.write_npz(&path).unwrap();
    b.write_npz(&path).unwrap();
    assert_eq!(Episode::read_npz(&path).unwrap(), b);
    let names: Vec<_> = fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    assert_eq!(names, ["20240101T000000_0_3.npz"]);
    // A failed write (directory missing) leaves nothing and reports the path.
    let err = a.write_npz(dir.join("missing/x_0_3.npz")).unwrap_err();
    assert!(matches!(err, Error::Io { .. }), "{err:?}");
}

#[test]
fn write_episode_layout_and_loader_order() {
    let root = scratch("layout");
    let eps: Vec<Episode> = (0..4)
        .map(|i| episode(2 + i, 2, 1, 3, i % 2 == 0))
        .collect();
    // Written out of order and in two collectors; loading an ancestor finds all of them.
    let mut paths = Vec::new();
    for &(idx, coll) in &[(10usize, "rnd"), (2, "rnd"), (1, "proto"), (3, "rnd")] {
        let ep = &eps[[1, 2, 3, 10].iter().position(|&i| i == idx).unwrap()];
        paths.push(Dataset::write_episode(&root, "walker", coll, idx, ep).unwrap());
    }
    let p = &paths[0];
    assert_eq!(p.parent().unwrap(), root.join("walker/rnd/buffer"));
    let name = p.file_name().unwrap().to_str().unwrap();
    let (stamp, rest) = name.split_once('_').unwrap();
    assert_eq!(stamp.len(), 15);
    assert_eq!(&stamp[8..9], "T");
    assert!(
        stamp
            .chars()
            .filter(|c| *c != 'T')
            .all(|c| c.is_ascii_digit())
    );
    assert_eq!(rest, format!("10_{}.npz", eps[3].transitions()));
    assert_eq!(
        parse_episode_file_name(p),
        Some((10, eps[3].transitions() as u64))
    );
    fs::write(root.join("walker/rnd/video.mp4"), b"ignored").unwrap();

    let ds = Dataset::load(&root).unwrap();
    assert_eq!(ds.num_episodes(), 4);
    assert_eq!(ds.episodes(), &eps[..]); // sorted by idx 1, 2, 3, 10
    assert_eq!(ds.num_transitions(), 2 + 3 + 4 + 5);
    assert_eq!(ds.root(), Some(root.as_path()));
    assert_eq!(ds.files()[3], paths[0]);
    // The buffer directory itself works too, and `load_first` stops early.
    let rnd = Dataset::load(root.join("walker/rnd/buffer")).unwrap();
    assert_eq!(rnd.num_episodes(), 3);
    assert_eq!(Dataset::load_first(&root, 2).unwrap().episodes(), &eps[..2]);
    // Writing an index again replaces that episode (no duplicate file).
    Dataset::write_episode(&root, "walker", "rnd", 2, &eps[0]).unwrap();
    let again = Dataset::load(root.join("walker/rnd")).unwrap();
    assert_eq!(again.num_episodes(), 3);
    assert_eq!(again.episodes()[0], eps[0]);
    assert!(Dataset::write_episode(&root, "a/b", "rnd", 0, &eps[0]).is_err());
}

#[test]
fn utc_stamps_and_file_names() {
    let at = |s: u64| utc_stamp(UNIX_EPOCH + Duration::from_secs(s));
    assert_eq!(at(0), "19700101T000000");
    assert_eq!(at(951_782_400), "20000229T000000");
    assert_eq!(at(1_700_000_000), "20231114T221320");
    assert_eq!(at(4_102_444_799), "20991231T235959");
    assert_eq!(at(4_107_542_399 + 1), "21000301T000000"); // 2100 is not a leap year
    assert_eq!(
        episode_file_name("20240101T000000", 7, 1000),
        "20240101T000000_7_1000.npz"
    );
    assert_eq!(
        parse_episode_file_name(Path::new("a/20240101T000000_7_1000.npz")),
        Some((7, 1000))
    );
    assert_eq!(parse_episode_file_name(Path::new("dataset.npz")), None);
    assert_eq!(parse_episode_file_name(Path::new("7_1000.npz")), None);
}

#[test]
fn episode_validation_and_builder() {
    let good = episode(3, 2, 1, 1, false).into_parts();
    let bad = |f: &dyn Fn(&mut EpisodeParts)| {
        let mut p = good.clone();
        f(&mut p);
        Episode::new(p).unwrap_err()
    };
    assert!(matches!(
        bad(&|p| p.actions.pop().map(drop).unwrap()),
        Error::Shape { .. }
    ));
    assert!(matches!(bad(&|p| p.rewards.push(0.0)), Error::Shape { .. }));
    assert!(matches!(bad(&|p| p.states.push(0.0)), Error::Shape { .. }));
    assert!(matches!(bad(&|p| p.obs_dim = 0), Error::Shape { .. }));
    assert!(matches!(
        bad(&|p| p.observations[3] = f32::NAN),
        Error::InvalidConfig(_)
    ));
    assert!(matches!(
        bad(&|p| p.discounts[1] = 2.0),
        Error::InvalidConfig(_)
    ));

    let mut b = EpisodeBuilder::new(2, &[0.5], &[1.0, 2.0]);
    assert!(b.push(&[1.0], &[0.5], 0.0, 1.0, &[1.0, 2.0]).is_err()); // action width
    assert!(EpisodeBuilder::new(2, &[0.5], &[]).finish().is_err()); // no step
    b.push(&[1.0, -1.0], &[0.25], 0.5, 1.0, &[3.0, 4.0])
        .unwrap();
    let step = fpmem::envs::Step {
        observation: vec![0.125],
        reward: -1.0,
        terminated: true,
        truncated: false,
    };
    b.push_step(
        &fpmem::envs::Action::Continuous(vec![0.5, 0.5]),
        &step,
        &[5.0, 6.0],
    )
    .unwrap();
    assert_eq!(b.transitions(), 2);
    let ep = b.finish().unwrap();
    assert_eq!(ep.actions(), &[0.0, 0.0, 1.0, -1.0, 0.5, 0.5]);
    assert_eq!(ep.observations(), &[0.5, 0.25, 0.125]);
    assert_eq!(ep.rewards(), &[0.0, 0.5, -1.0]);
    assert_eq!(ep.discounts(), &[1.0, 1.0, 0.0]);
    assert_eq!(ep.state(2), &[5.0, 6.0]);
    assert!(ep.terminated());
}

// ------------------------------------------------------------------------------------------
// Dataset summary and environment check

fn spec(obs: usize, action_space: ActionSpace, state_dim: usize) -> EnvSpec {
    EnvSpec {
        name: "TestEnv".into(),
        observation_space: ObservationSpace::Box {
            low: vec![-1.0; obs],
            high: vec![1.0; obs],
        },
        action_space,
        max_episode_steps: 10,
        state_dim,
        tasks: vec!["task".into()],
    }
}

#[test]
fn dataset_info_json_and_display() {
    let ds = Dataset::from_episodes(vec![episode(3, 2, 1, 1, true), episode(5, 2, 1, 1, false)])
        .unwrap();
    let info = DatasetInfo::of(&ds);
    assert_eq!(
        (
            info.episodes,
            info.transitions,
            info.min_episode_len,
            info.max_episode_len
        ),
        (2, 8, 3, 5)
    );
    assert_eq!(info.terminated_episodes, 1);
    assert_eq!(info.observation_min, [1.0, 2.0]);
    assert_eq!(info.observation_max, [51.0, 52.0]);
    assert_eq!(info.action_min, [100.0]); // the dummy row 0 is left out
    assert_eq!(info.action_max, [500.0]);
    assert_eq!((info.reward_min, info.reward_max), (0.001, 0.005));
    let json: serde_json::Value = serde_json::to_value(&info).unwrap();
    for (k, v) in [
        ("episodes", 2),
        ("transitions", 8),
        ("obs_dim", 2),
        ("action_dim", 1),
        ("state_dim", 1),
    ] {
        assert_eq!(json[k], v, "{k}");
    }
    let text = info.to_string();
    assert!(text.lines().count() >= 8, "{text}");
    assert!(
        text.contains("episodes:     2") && text.contains("transitions:  8"),
        "{text}"
    );
}

#[test]
fn check_compatible_with_env_spec() {
    let ds = Dataset::from_episodes(vec![episode(3, 2, 1, 4, false)]).unwrap();
    let cont = ActionSpace::Continuous {
        dim: 1,
        low: vec![-1000.0],
        high: vec![1000.0],
    };
    ds.check_compatible(&spec(2, cont.clone(), 4)).unwrap();
    let err = ds
        .check_compatible(&spec(3, cont, 5))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("observation width 2") && err.contains("observes 3"),
        "{err}"
    );
    assert!(err.contains("state width 5"), "{err}");
    let err = ds
        .check_compatible(&spec(2, ActionSpace::Discrete(2), 4))
        .unwrap_err()
        .to_string();
    assert!(err.contains("not an index of Discrete(2)"), "{err}");
    let two = ActionSpace::Continuous {
        dim: 2,
        low: vec![-1.0; 2],
        high: vec![1.0; 2],
    };
    let err = ds
        .check_compatible(&spec(2, two, 4))
        .unwrap_err()
        .to_string();
    assert!(err.contains("action width 1"), "{err}");
    // Discrete actions stored as one index column.
    let mut b = EpisodeBuilder::new(1, &[0.0, 0.0], &[0.0; 4]);
    b.push(&[1.0], &[0.1, 0.1], 0.0, 1.0, &[0.0; 4]).unwrap();
    let ds = Dataset::from_episodes(vec![b.finish().unwrap()]).unwrap();
    ds.check_compatible(&spec(2, ActionSpace::Discrete(2), 4))
        .unwrap();
}

// ------------------------------------------------------------------------------------------
// Sampler

/// The 2-transition episode of the padding tests: o_k = [10k + 1, 10k + 2], action rows
/// [0], [5], [7] (a_0 = 5, a_1 = 7), rewards [0, 0.5, 0.25], terminated.
fn tiny() -> Dataset {
    let ep = Episode::new(EpisodeParts {
        obs_dim: 2,
        action_dim: 1,
        state_dim: 0,
        observations: vec![1.0, 2.0, 11.0, 12.0, 21.0, 22.0],
        actions: vec![0.0, 5.0, 7.0],
        rewards: vec![0.0, 0.5, 0.25],
        discounts: vec![1.0, 1.0, 0.0],
        states: vec![],
    })
    .unwrap();
    Dataset::from_episodes(vec![ep]).unwrap()
}

struct Item<'a> {
    obs: &'a [f32],
    next_obs: &'a [f32],
    act: &'a [f32],
    next_act: &'a [f32],
    goal: &'a [f32],
    next_goal: &'a [f32],
}

fn item(b: &WindowBatch, i: usize) -> Item<'_> {
    let (l, o, a, g) = (b.window, b.obs_dim, b.action_dim, b.goal_dim);
    Item {
        obs: &b.observations[i * l * o..(i + 1) * l * o],
        next_obs: &b.next_observations[i * l * o..(i + 1) * l * o],
        act: &b.actions[i * l * a..(i + 1) * l * a],
        next_act: &b.next_actions[i * l * a..(i + 1) * l * a],
        goal: &b.goals[i * g..(i + 1) * g],
        next_goal: &b.next_goals[i * g..(i + 1) * g],
    }
}

#[test]
fn windows_at_episode_start_zero_padding() {
    let ds = tiny();
    let cfg = SamplerConfig::default().with_batch_size(64).with_window(4);
    let b = WindowSampler::new(&ds, cfg, 1).unwrap().sample();
    assert_eq!(b.obs_shape(), [64, 4, 2]);
    let mut seen = [false; 2];
    for i in 0..64 {
        let it = item(&b, i);
        let t = b.steps[i];
        seen[t] = true;
        assert_eq!(
            (b.positions[i], b.next_positions[i]),
            (t as i64 + 1, t as i64 + 2)
        );
        match t {
            0 => {
                assert_eq!(it.obs, &[0., 0., 0., 0., 0., 0., 1., 2.]);
                assert_eq!(it.next_obs, &[0., 0., 0., 0., 1., 2., 11., 12.]);
                assert_eq!(it.act, &[0., 0., 0., 5.]);
                assert_eq!(it.next_act, &[0., 0., 5., 7.]);
                assert_eq!((it.goal, it.next_goal), (&[1., 2.][..], &[11., 12.][..]));
                assert_eq!((b.discounts[i], b.rewards[i]), (GAMMA, 0.5));
            }
            1 => {
                assert_eq!(it.obs, &[0., 0., 0., 0., 1., 2., 11., 12.]);
                assert_eq!(it.next_obs, &[0., 0., 1., 2., 11., 12., 21., 22.]);
                assert_eq!(it.act, &[0., 0., 5., 7.]);
                assert_eq!(it.next_act, &[0., 5., 7., 0.]); // a_2 does not exist
                assert_eq!((it.goal, it.next_goal), (&[11., 12.][..], &[21., 22.][..]));
                // The terminal transition: γ · discount[T] = 0.
                assert_eq!((b.discounts[i], b.rewards[i]), (0.0, 0.25));
            }
            _ => unreachable!(),
        }
    }
    assert_eq!(seen, [true, true]);
}

#[test]
fn windows_at_episode_start_repeat_first() {
    let ds = tiny();
    let cfg = SamplerConfig::default()
        .with_batch_size(64)
        .with_window(4)
        .with_padding(Padding::RepeatFirst);
    let b = WindowSampler::new(&ds, cfg, 2).unwrap().sample();
    let mut seen = [false; 2];
    for i in 0..64 {
        let it = item(&b, i);
        let t = b.steps[i];
        seen[t] = true;
        match t {
            0 => {
                assert_eq!(it.obs, &[1., 2., 1., 2., 1., 2., 1., 2.]);
                assert_eq!(it.next_obs, &[1., 2., 1., 2., 1., 2., 11., 12.]);
                // Actions before the start are the zero dummy in both modes.
                assert_eq!(it.act, &[0., 0., 0., 5.]);
                assert_eq!(it.next_act, &[0., 0., 5., 7.]);
            }
            1 => {
                assert_eq!(it.obs, &[1., 2., 1., 2., 1., 2., 11., 12.]);
                assert_eq!(it.next_obs, &[1., 2., 1., 2., 11., 12., 21., 22.]);
                assert_eq!(it.act, &[0., 0., 5., 7.]);
                assert_eq!(it.next_act, &[0., 5., 7., 0.]);
                assert_eq!(b.discounts[i], 0.0);
            }
            _ => unreachable!(),
        }
    }
    assert_eq!(seen, [true, true]);
}

/// Naive reference: o_k (or padding) and a_k = action[k + 1] (or 0).
fn reference_obs(ep: &Episode, k: isize, padding: Padding) -> Vec<f32> {
    if k >= 0 {
        ep.observation(k as usize).to_vec()
    } else if padding == Padding::RepeatFirst {
        ep.observation(0).to_vec()
    } else {
        vec![0.0; ep.obs_dim()]
    }
}
fn reference_action(ep: &Episode, k: isize) -> Vec<f32> {
    if k >= 0 && ((k + 1) as usize) < ep.rows() {
        ep.action((k + 1) as usize).to_vec()
    } else {
        vec![0.0; ep.action_dim()]
    }
}

#[test]
fn windows_and_actions_align_with_reference() {
    let eps = vec![
        episode(9, 3, 2, 1, false),
        episode(2, 3, 2, 1, true),
        episode(20, 3, 2, 1, true),
    ];
    let ds = Dataset::from_episodes(eps).unwrap();
    for padding in [Padding::Zeros, Padding::RepeatFirst] {
        let l = 5;
        let cfg = SamplerConfig::default()
            .with_batch_size(200)
            .with_window(l)
            .with_padding(padding)
            .with_gamma(0.9);
        let b = WindowSampler::new(&ds, cfg, 3).unwrap().sample();
        for i in 0..200 {
            let ep = &ds.episodes()[b.episodes[i]];
            let t = b.steps[i] as isize;
            assert!(b.steps[i] < ep.transitions());
            let it = item(&b, i);
            for r in 0..l {
                let k = t - l as isize + 1 + r as isize;
                assert_eq!(&it.obs[r * 3..r * 3 + 3], reference_obs(ep, k, padding));
                assert_eq!(
                    &it.next_obs[r * 3..r * 3 + 3],
                    reference_obs(ep, k + 1, padding)
                );
                assert_eq!(&it.act[r * 2..r * 2 + 2], reference_action(ep, k));
                assert_eq!(&it.next_act[r * 2..r * 2 + 2], reference_action(ep, k + 1));
            }
            // a_t (last row of A_t) is action[t + 1]; O_{t+1} ends with o_{t+1}.
            assert_eq!(&it.act[(l - 1) * 2..], ep.action(b.steps[i] + 1));
            assert_eq!(&it.next_obs[(l - 1) * 3..], ep.observation(b.steps[i] + 1));
            assert_eq!(it.goal, ep.observation(b.steps[i]));
            assert_eq!(it.next_goal, ep.observation(b.steps[i] + 1));
            assert_eq!(b.discounts[i], 0.9 * ep.discounts()[b.steps[i] + 1]);
            assert_eq!(b.rewards[i], ep.rewards()[b.steps[i] + 1]);
        }
    }
}

#[test]
fn goal_column_subset() {
    let ds = Dataset::from_episodes(vec![episode(6, 3, 1, 0, false)]).unwrap();
    let cfg = SamplerConfig::default()
        .with_batch_size(16)
        .with_window(2)
        .with_goal_columns(Some(vec![2, 0]));
    let b = WindowSampler::new(&ds, cfg, 0).unwrap().sample();
    assert_eq!(b.goal_dim, 2);
    for i in 0..16 {
        let o = ds.episodes()[0].observation(b.steps[i]);
        let o1 = ds.episodes()[0].observation(b.steps[i] + 1);
        assert_eq!(item(&b, i).goal, &[o[2], o[0]]);
        assert_eq!(item(&b, i).next_goal, &[o1[2], o1[0]]);
    }
    let bad = SamplerConfig::default().with_goal_columns(Some(vec![3]));
    assert!(matches!(
        WindowSampler::new(&ds, bad, 0),
        Err(Error::InvalidConfig(_))
    ));
    let bad = SamplerConfig::default().with_goal_columns(Some(vec![]));
    assert!(WindowSampler::new(&ds, bad, 0).is_err());
}

#[test]
fn terminal_transition_drawn_by_default_not_with_exclude_last() {
    let ds = Dataset::from_episodes(vec![episode(4, 1, 1, 0, true)]).unwrap();
    let cfg = SamplerConfig::default().with_batch_size(400).with_window(2);
    let b = WindowSampler::new(&ds, cfg.clone(), 5).unwrap().sample();
    let last: Vec<usize> = (0..400).filter(|&i| b.steps[i] == 3).collect();
    assert!(!last.is_empty());
    for &i in &last {
        assert_eq!(b.discounts[i], 0.0);
    }
    assert!(
        (0..400)
            .filter(|&i| b.steps[i] != 3)
            .all(|i| b.discounts[i] == GAMMA)
    );
    let cfg = cfg.with_transitions(TransitionRange::ExcludeLast);
    let b = WindowSampler::new(&ds, cfg.clone(), 5).unwrap().sample();
    assert!(b.steps.iter().all(|&t| t <= 2));
    assert!(b.steps.contains(&0) && b.steps.contains(&2));
    // With only one-transition episodes nothing can be drawn.
    let one = Dataset::from_episodes(vec![episode(1, 1, 1, 0, true)]).unwrap();
    assert!(matches!(
        WindowSampler::new(&one, cfg, 0),
        Err(Error::InvalidConfig(_))
    ));
}

#[test]
fn episodes_drawn_in_proportion_to_length() {
    // Lengths 1 and 9: P(episode 0) = 0.1.
    let ds = Dataset::from_episodes(vec![episode(1, 1, 1, 0, false), episode(9, 1, 1, 0, false)])
        .unwrap();
    let cfg = SamplerConfig::default().with_batch_size(512).with_window(2);
    let mut s = WindowSampler::new(&ds, cfg.clone(), 11).unwrap();
    let mut counts = [0usize; 2];
    let mut steps = [0usize; 9];
    let mut batch = WindowBatch::default();
    for _ in 0..10 {
        s.sample_into(&mut batch);
        for i in 0..512 {
            counts[batch.episodes[i]] += 1;
            if batch.episodes[i] == 1 {
                steps[batch.steps[i]] += 1;
            }
        }
    }
    // Expected 512 ± 21 (one sd); allow ±25 %.
    assert!((384..=640).contains(&counts[0]), "{counts:?}");
    // Within an episode, t is uniform: each of the 9 steps ≈ 512.
    assert!(steps.iter().all(|&c| (384..=640).contains(&c)), "{steps:?}");
    // Uniform episode weighting: ≈ half each.
    let cfg = cfg.with_episodes(EpisodeWeighting::Uniform);
    let b = WindowSampler::new(&ds, cfg, 11).unwrap().sample();
    let n0 = b.episodes.iter().filter(|&&e| e == 0).count();
    assert!((200..=312).contains(&n0), "{n0}");
}

#[test]
fn seeding_is_deterministic() {
    let ds = Dataset::from_episodes(vec![episode(30, 2, 1, 0, false), episode(7, 2, 1, 0, true)])
        .unwrap();
    let cfg = SamplerConfig::default().with_batch_size(32).with_window(6);
    let mut a = WindowSampler::new(&ds, cfg.clone(), 42).unwrap();
    let mut b = WindowSampler::new(&ds, cfg.clone(), 42).unwrap();
    let first = a.sample();
    assert_eq!(first, b.sample());
    assert_eq!(a.sample(), b.sample());
    let mut c = WindowSampler::new(&ds, cfg, 43).unwrap();
    assert_ne!(first.steps, c.sample().steps);
    c.reseed(42);
    assert_eq!(c.sample(), first);
    // sample_into with reused buffers gives the same batch as sample.
    let mut reused = WindowBatch::default();
    a.reseed(7);
    a.sample_into(&mut reused);
    a.sample_into(&mut reused);
    b.reseed(7);
    b.sample();
    assert_eq!(reused, b.sample());
}

#[test]
fn frame_stack_view() {
    // o_k = [10k + 1, 10k + 2]; k = 4 frames, clamped at 0.
    let ds = Dataset::from_episodes(vec![episode(5, 2, 1, 0, true)]).unwrap();
    let cfg = SamplerConfig::default().with_batch_size(100).with_window(8);
    let mut s = WindowSampler::new(&ds, cfg, 9).unwrap();
    let stack = FrameStack::default();
    assert_eq!((stack.frames, stack.goal_frames), (4, 1));
    let b = s.sample_frames(&stack);
    let o = |k: usize| [10.0 * k as f32 + 1.0, 10.0 * k as f32 + 2.0];
    let cat = |ks: [usize; 4]| ks.iter().flat_map(|&k| o(k)).collect::<Vec<f32>>();
    let mut seen = [false; 5];
    for i in 0..100 {
        let t = b.steps[i];
        seen[t] = true;
        let (st, st1) = (
            &b.observations[i * 8..(i + 1) * 8],
            &b.next_observations[i * 8..(i + 1) * 8],
        );
        let expected = match t {
            0 => (cat([0, 0, 0, 0]), cat([0, 0, 0, 1])),
            1 => (cat([0, 0, 0, 1]), cat([0, 0, 1, 2])),
            2 => (cat([0, 0, 1, 2]), cat([0, 1, 2, 3])),
            3 => (cat([0, 1, 2, 3]), cat([1, 2, 3, 4])),
            4 => (cat([1, 2, 3, 4]), cat([2, 3, 4, 5])),
            _ => unreachable!(),
        };
        assert_eq!((st.to_vec(), st1.to_vec()), expected, "t = {t}");
        assert_eq!(b.actions[i], 100.0 * (t + 1) as f32);
        assert_eq!(&b.goals[i * 2..i * 2 + 2], o(t));
        assert_eq!(&b.next_goals[i * 2..i * 2 + 2], o(t + 1));
        assert_eq!(b.discounts[i], if t == 4 { 0.0 } else { GAMMA });
    }
    assert_eq!(seen, [true; 5]);
    // Two goal frames, clamped at 0.
    let b = s.sample_frames(&FrameStack {
        frames: 4,
        goal_frames: 2,
    });
    for i in 0..100 {
        let t = b.steps[i];
        let g: Vec<f32> = [t.saturating_sub(1), t]
            .iter()
            .flat_map(|&k| o(k))
            .collect();
        let g1: Vec<f32> = [t, t + 1].iter().flat_map(|&k| o(k)).collect();
        assert_eq!(&b.goals[i * 4..(i + 1) * 4], g.as_slice());
        assert_eq!(&b.next_goals[i * 4..(i + 1) * 4], g1.as_slice());
    }
}

#[test]
fn to_tensors_shapes_on_ndarray() {
    type B = NdArray;
    let device = Default::default();
    let ds = Dataset::from_episodes(vec![episode(12, 3, 2, 0, true)]).unwrap();
    let cfg = SamplerConfig::default()
        .with_batch_size(5)
        .with_window(4)
        .with_goal_columns(Some(vec![1]));
    let mut s = WindowSampler::new(&ds, cfg, 0).unwrap();
    let b = s.sample();
    let t = b.to_tensors::<B>(&device);
    assert_eq!(t.observations.dims(), [5, 4, 3]);
    assert_eq!(t.next_observations.dims(), [5, 4, 3]);
    assert_eq!(t.actions.dims(), [5, 4, 2]);
    assert_eq!(t.next_actions.dims(), [5, 4, 2]);
    assert_eq!(t.goals.dims(), [5, 1]);
    assert_eq!(t.next_goals.dims(), [5, 1]);
    assert_eq!(t.discounts.dims(), [5, 1]);
    assert_eq!(t.rewards.dims(), [5, 1]);
    assert_eq!(t.positions.dims(), [5]);
    assert_eq!(t.next_positions.dims(), [5]);
    assert_eq!(
        t.observations.to_data().to_vec::<f32>().unwrap(),
        b.observations
    );
    let pos: Vec<i64> = t
        .positions
        .to_data()
        .convert::<i64>()
        .to_vec::<i64>()
        .unwrap();
    assert_eq!(pos, b.positions);
    let f = s
        .sample_frames(&FrameStack::default())
        .into_tensors::<B>(&device);
    assert_eq!(f.observations.dims(), [5, 12]);
    assert_eq!(f.next_observations.dims(), [5, 12]);
    assert_eq!(f.actions.dims(), [5, 2]);
    assert_eq!(f.goals.dims(), [5, 1]);
    assert_eq!(f.discounts.dims(), [5, 1]);
    assert_eq!(f.positions.dims(), [5]);
}

#[test]
fn sampler_config_errors() {
    let ds = tiny();
    for cfg in [
        SamplerConfig::default().with_batch_size(0),
        SamplerConfig::default().with_window(0),
        SamplerConfig::default().with_gamma(1.5),
        SamplerConfig::default().with_gamma(f32::NAN),
    ] {
        assert!(matches!(
            WindowSampler::new(&ds, cfg, 0),
            Err(Error::InvalidConfig(_))
        ));
    }
    // Owned and shared datasets work as well as references.
    let shared = std::sync::Arc::new(tiny());
    let mut s = WindowSampler::new(shared, SamplerConfig::default().with_batch_size(2), 0).unwrap();
    assert_eq!(s.sample().obs_shape(), [2, 64, 2]);
    let mut s = WindowSampler::new(tiny(), SamplerConfig::default().with_batch_size(2), 0).unwrap();
    assert_eq!(s.dataset().num_episodes(), 1);
    assert_eq!(s.sample().batch_size, 2);
}

// ------------------------------------------------------------------------------------------
// numpy-written fixtures (generated once with numpy 2.4.6; see `check_numpy_fixture` for the
// values: observation = arange(8).reshape(4, 2) * 0.5, action = [[0], [1], [0], [1]],
// reward = [[0], [0.1], [0.2], [-1]], discount = [[1], [1], [1], [0]],
// physics = arange(12).reshape(4, 3) / 3.0 as float64).

/// `np.savez_compressed` (numpy 2.4.6) of the fixture episode, reward/discount `[T+1, 1]`.
const NUMPY_COMPRESSED_HEX: &str = concat!(
    "504b03042d00000008000000210031a14c51ffffffffffffffff0f0014006f62736572766174696f6e2e6e7079010010",
    "00a0000000000000005c000000000000009bec17ea1b10c9c850c650ad9e925a9c5ca46ea5a06e9366a2aea3a09e965f",
    "54529498179f5f94920a12774bcc294e058a17672416a402f91a263a0a469a3a0ab50a64032e0608b067606800e20340",
    "cce0c0c0a000c40e409ce00000504b03042d00000008000000210000453cb9ffffffffffffffff0a001400616374696f",
    "6e2e6e70790100100090000000000000004c000000000000009bec17ea1b10c9c850c650ad9e925a9c5ca46ea5a06e93",
    "66a2aea3a09e965f54529498179f5f94920a12774bcc294e058a17672416a402f91a263a0a869a3a0ab50a64032e0630",
    "68b087d100504b03042d0000000800000021002805d917ffffffffffffffff0a0014007265776172642e6e7079010010",
    "00900000000000000055000000000000009bec17ea1b10c9c850c650ad9e925a9c5ca46ea5a06e9366a2aea3a09e965f",
    "54529498179f5f94920a12774bcc294e058a17672416a402f91a263a0a869a3a0ab50a64032e0620387be68cedd9333e",
    "760c0c0dfb01504b03042d000000080000002100011c62aaffffffffffffffff0c001400646973636f756e742e6e7079",
    "0100100090000000000000004e000000000000009bec17ea1b10c9c850c650ad9e925a9c5ca46ea5a06e9366a2aea3a0",
    "9e965f54529498179f5f94920a12774bcc294e058a17672416a402f91a263a0a869a3a0ab50a64032e0686067b046660",
    "0000504b03042d000000080000002100f7e564b1ffffffffffffffff0b001400706879736963732e6e707901001000e0",
    "0000000000000072000000000000009bec17ea1b10c9c850c650ad9e925a9c5ca46ea5a06e9366a1aea3a09e965f5452",
    "9498179f5f94920a12774bcc294e058a17672416a402f91a263a0ac69a3a0ab50a64032e0628080583abf610faa93d44",
    "f40394ffd57ef52a10f80515677080f0991c20f2ac0e10610ea83817549cd70100504b01022d032d0000000800000021",
    "0031a14c515c000000a00000000f00000000000000000000008001000000006f62736572766174696f6e2e6e7079504b",
    "01022d032d00000008000000210000453cb94c000000900000000a000000000000000000000080019d00000061637469",
    "6f6e2e6e7079504b01022d032d0000000800000021002805d91755000000900000000a00000000000000000000008001",
    "250100007265776172642e6e7079504b01022d032d000000080000002100011c62aa4e000000900000000c0000000000",
    "0000000000008001b6010000646973636f756e742e6e7079504b01022d032d000000080000002100f7e564b172000000",
    "e00000000b0000000000000000000000800142020000706879736963732e6e7079504b05060000000005000500200100",
    "00f10200000000",
);

/// `np.savez` (stored, no compression) of the same episode with reward/discount `[T+1]`.
const NUMPY_STORED_HEX: &str = concat!(
    "504b03042d00000000000000210031a14c51ffffffffffffffff0f0014006f62736572766174696f6e2e6e7079010010",
    "00a000000000000000a000000000000000934e554d5059010076007b276465736372273a20273c6634272c2027666f72",
    "7472616e5f6f72646572273a2046616c73652c20277368617065273a2028342c2032292c207d20202020202020202020",
    "202020202020202020202020202020202020202020202020202020202020202020202020202020202020202020202020",
    "0a000000000000003f0000803f0000c03f00000040000020400000404000006040504b03042d00000000000000210000",
    "453cb9ffffffffffffffff0a001400616374696f6e2e6e70790100100090000000000000009000000000000000934e55",
    "4d5059010076007b276465736372273a20273c6634272c2027666f727472616e5f6f72646572273a2046616c73652c20",
    "277368617065273a2028342c2031292c207d202020202020202020202020202020202020202020202020202020202020",
    "202020202020202020202020202020202020202020202020202020200a000000000000803f000000000000803f504b03",
    "042d000000000000002100d0904506ffffffffffffffff0a0014007265776172642e6e70790100100090000000000000",
    "009000000000000000934e554d5059010076007b276465736372273a20273c6634272c2027666f727472616e5f6f7264",
    "6572273a2046616c73652c20277368617065273a2028342c292c207d2020202020202020202020202020202020202020",
    "202020202020202020202020202020202020202020202020202020202020202020202020202020200a00000000cdcccc",
    "3dcdcc4c3e000080bf504b03042d000000000000002100f989febbffffffffffffffff0c001400646973636f756e742e",
    "6e70790100100090000000000000009000000000000000934e554d5059010076007b276465736372273a20273c663427",
    "2c2027666f727472616e5f6f72646572273a2046616c73652c20277368617065273a2028342c292c207d202020202020",
    "202020202020202020202020202020202020202020202020202020202020202020202020202020202020202020202020",
    "2020202020200a0000803f0000803f0000803f00000000504b03042d000000000000002100f7e564b1ffffffffffffff",
    "ff0b001400706879736963732e6e707901001000e000000000000000e000000000000000934e554d5059010076007b27",
    "6465736372273a20273c6638272c2027666f727472616e5f6f72646572273a2046616c73652c20277368617065273a20",
    "28342c2033292c207d202020202020202020202020202020202020202020202020202020202020202020202020202020",
    "202020202020202020202020202020202020200a0000000000000000555555555555d53f555555555555e53f00000000",
    "0000f03f555555555555f53fabaaaaaaaaaafa3f0000000000000040abaaaaaaaaaa0240555555555555054000000000",
    "00000840abaaaaaaaaaa0a405555555555550d40504b01022d032d00000000000000210031a14c51a0000000a0000000",
    "0f00000000000000000000008001000000006f62736572766174696f6e2e6e7079504b01022d032d0000000000000021",
    "0000453cb990000000900000000a00000000000000000000008001e1000000616374696f6e2e6e7079504b01022d032d",
    "000000000000002100d090450690000000900000000a00000000000000000000008001ad0100007265776172642e6e70",
    "79504b01022d032d000000000000002100f989febb90000000900000000c000000000000000000000080017902000064",
    "6973636f756e742e6e7079504b01022d032d000000000000002100f7e564b1e0000000e00000000b0000000000000000",
    "000000800147030000706879736963732e6e7079504b0506000000000500050020010000640400000000",
);

// ------------------------------------------------------------------------------------------
// HILP future goals

/// `e` episodes of `t` transitions whose observation row k of episode i is `[1000 i + k]`, so a
/// goal value names its episode and row.
fn indexed_episodes(e: usize, t: usize) -> Dataset {
    let eps = (0..e)
        .map(|i| {
            Episode::new(EpisodeParts {
                obs_dim: 1,
                action_dim: 1,
                state_dim: 0,
                observations: (0..=t).map(|k| (1000 * i + k) as f32).collect(),
                actions: vec![0.0; t + 1],
                rewards: vec![0.0; t + 1],
                discounts: vec![1.0; t + 1],
                states: vec![],
            })
            .unwrap()
        })
        .collect();
    Dataset::from_episodes(eps).unwrap()
}

/// `(episode, row)` of a goal of [`indexed_episodes`].
fn goal_origin(v: f32) -> (usize, usize) {
    let v = v as usize;
    (v / 1000, v % 1000)
}

#[test]
fn future_goals_lie_later_in_the_same_episode() {
    let ds = indexed_episodes(3, 200);
    let fg = FutureGoals {
        p_geom: 0.25,
        p_current: 0.0,
        p_random: 0.0,
    };
    let cfg = SamplerConfig::default()
        .with_batch_size(2000)
        .with_window(2)
        .with_future_goals(fg);
    let b = WindowSampler::new(&ds, cfg, 5).unwrap().sample();
    assert_eq!(b.future_goals.len(), 2000);
    let mut offsets = 0.0;
    for i in 0..b.batch_size {
        let (e, row) = goal_origin(b.future_goals[i]);
        let t = b.steps[i];
        assert_eq!(e, b.episodes[i], "item {i}: goal from another episode");
        assert!(row > t && row <= 200, "item {i}: t {t}, goal row {row}");
        offsets += (row - t) as f64;
    }
    // Geom(0.25) on {1, 2, …} has mean 4 (slightly less with clipping at the episode end).
    let mean = offsets / 2000.0;
    assert!((3.5..=4.3).contains(&mean), "{mean}");
    // The tensor view carries them; batches without future goals carry none.
    let tb = b.to_tensors::<NdArray>(&Default::default());
    assert_eq!(tb.future_goals.map(|t| t.dims()), Some([2000, 1]));
    let plain = SamplerConfig::default().with_batch_size(8).with_window(2);
    let b = WindowSampler::new(&ds, plain, 5).unwrap().sample();
    assert!(b.future_goals.is_empty());
    assert!(
        b.to_tensors::<NdArray>(&Default::default())
            .future_goals
            .is_none()
    );
}

#[test]
fn future_goal_fractions_follow_the_authors_defaults() {
    let ds = indexed_episodes(20, 50);
    let cfg = SamplerConfig::default()
        .with_batch_size(8000)
        .with_window(1)
        .with_future_goals(FutureGoals::AUTHORS);
    let b = WindowSampler::new(&ds, cfg, 11).unwrap().sample();
    let (mut current, mut other_episode, mut later) = (0usize, 0usize, 0usize);
    for i in 0..b.batch_size {
        let (e, row) = goal_origin(b.future_goals[i]);
        if e != b.episodes[i] {
            other_episode += 1;
        } else if row == b.steps[i] {
            current += 1;
        } else if row > b.steps[i] {
            later += 1;
        }
    }
    let f = |c: usize| c as f64 / 8000.0;
    // Current: 0.2 (+ random draws that hit it, ≈ 0.3/1000); random from another episode:
    // 0.3 · 19/20; future: 0.5 (+ random draws later in the same episode, ≤ 0.3/20).
    assert!((f(current) - 0.2).abs() < 0.02, "current {}", f(current));
    assert!(
        (f(other_episode) - 0.285).abs() < 0.02,
        "random {}",
        f(other_episode)
    );
    assert!((0.48..=0.53).contains(&f(later)), "future {}", f(later));
}

#[test]
fn future_goals_are_deterministic_per_seed_and_checked() {
    let ds = indexed_episodes(4, 30);
    let cfg = SamplerConfig::default()
        .with_batch_size(64)
        .with_window(3)
        .with_future_goals(FutureGoals::ORIGINAL_HILP);
    let mut a = WindowSampler::new(&ds, cfg.clone(), 3).unwrap();
    let mut b = WindowSampler::new(&ds, cfg.clone(), 3).unwrap();
    let first = a.sample();
    assert_eq!(first, b.sample());
    let mut c = WindowSampler::new(&ds, cfg, 4).unwrap();
    assert_ne!(first.future_goals, c.sample().future_goals);
    let mut reused = WindowBatch::default();
    c.reseed(3);
    c.sample_into(&mut reused);
    assert_eq!(reused, first);
    for bad in [
        FutureGoals {
            p_geom: 0.0,
            ..FutureGoals::AUTHORS
        },
        FutureGoals {
            p_random: 1.0,
            ..FutureGoals::AUTHORS
        },
        FutureGoals {
            p_current: 0.8,
            p_random: 0.3,
            ..FutureGoals::AUTHORS
        },
    ] {
        let cfg = SamplerConfig::default().with_future_goals(bad);
        assert!(
            matches!(
                WindowSampler::new(&ds, cfg, 0),
                Err(Error::InvalidConfig(_))
            ),
            "{bad:?}"
        );
    }
}
