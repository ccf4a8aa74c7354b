//! Zero-padding for cross-domain inputs (`fpmem::envs::padded`, `Dataset::pad_to`,
//! `Dataset::concat`): a padded environment is the inner one with zero columns appended and
//! extra action components ignored; padded datasets keep every original value; bad widths and
//! discrete spaces are clear errors.

use fpmem::Error;
use fpmem::data::Dataset;
use fpmem::envs::{self, Action, ActionSpace, EnvOptions, Transition};
use fpmem::explore::{self, RandomExplorer};

fn padded(obs: usize, act: usize) -> EnvOptions {
    let mut o = EnvOptions::default();
    o.pad_to = Some([obs, act]);
    o
}

#[test]
fn padded_env_is_the_inner_env_with_zero_columns() {
    let name = "NoisyStatelessPendulumHard";
    let mut inner = envs::make(name, &EnvOptions::default()).unwrap();
    let mut pad = envs::make(name, &padded(5, 3)).unwrap();
    let (ow, aw) = (inner.spec().obs_dim(), inner.spec().action_space.width());
    assert_eq!(pad.spec().obs_dim(), 5);
    assert_eq!(pad.spec().action_space.width(), 3);
    assert_eq!(pad.spec().state_dim, inner.spec().state_dim);
    assert_eq!(pad.spec().tasks, inner.spec().tasks);
    let (a, b) = (inner.reset(Some(7)), pad.reset(Some(7)));
    assert_eq!(&b[..ow], &a[..]);
    assert!(b[ow..].iter().all(|&v| v == 0.0));
    for t in 0..50 {
        let u = ((t as f64) * 0.37).sin();
        let before = inner.state();
        let sa = inner.step(&Action::Continuous(vec![u; aw])).unwrap();
        // Extra components take any value in [-1, 1] and change nothing.
        let mut row = vec![u; aw];
        row.extend([0.9, -0.7][..3 - aw].iter());
        let padded_action = Action::Continuous(row);
        let sb = pad.step(&padded_action).unwrap();
        assert_eq!(&sb.observation[..ow], &sa.observation[..]);
        assert!(sb.observation[ow..].iter().all(|&v| v == 0.0));
        assert_eq!(sb.reward, sa.reward);
        assert_eq!(pad.state(), inner.state());
        let r = pad
            .task_reward(
                &pad.spec().tasks[0].clone(),
                &Transition {
                    state: &before,
                    action: &padded_action,
                    next_state: &pad.state(),
                },
            )
            .unwrap();
        assert_eq!(r, sa.reward);
        if sa.terminated || sa.truncated {
            break;
        }
    }
    // An action of the inner (unpadded) width is refused.
    pad.reset(Some(1));
    assert!(matches!(
        pad.step(&Action::Continuous(vec![0.0; aw])),
        Err(Error::InvalidAction { .. })
    ));
}

#[test]
fn bad_padding_is_a_clear_error() {
    let too_small = envs::make("StatelessPendulumHard", &padded(1, 1));
    assert!(matches!(too_small, Err(Error::InvalidConfig(m)) if m.contains("at least")));
    let discrete = envs::make("StatelessCartPoleHard", &padded(8, 4));
    assert!(matches!(discrete, Err(Error::InvalidConfig(m)) if m.contains("discrete")));
}

#[test]
fn padded_datasets_keep_every_value_and_concatenate() {
    let dir = std::env::temp_dir().join(format!("fpmem-padded-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let collect = |name: &str, root: &str| {
        let mut env = envs::make(name, &EnvOptions::default()).unwrap();
        let ActionSpace::Continuous { .. } = env.spec().action_space else {
            panic!("continuous env expected")
        };
        let mut ex = RandomExplorer::new(env.spec().action_space.clone(), 3);
        let out =
            explore::collect(env.as_mut(), &mut ex, 2, 3, &dir.join(root), &mut |_| {}).unwrap();
        Dataset::load(out).unwrap()
    };
    let a = collect("StatelessPendulumHard", "a");
    let b = collect("NoisyStatelessPendulumHard", "b");
    let mut pa = a.clone();
    pa.pad_to(6, 2, Some(a.state_dim() + 3)).unwrap();
    assert_eq!(
        (pa.obs_dim(), pa.action_dim(), pa.state_dim()),
        (6, 2, a.state_dim() + 3)
    );
    for (e0, e1) in a.episodes().iter().zip(pa.episodes()) {
        for t in 0..e0.rows() {
            assert_eq!(&e1.observation(t)[..a.obs_dim()], e0.observation(t));
            assert!(e1.observation(t)[a.obs_dim()..].iter().all(|&v| v == 0.0));
            assert_eq!(&e1.action(t)[..a.action_dim()], e0.action(t));
            assert_eq!(&e1.state(t)[..a.state_dim()], e0.state(t));
        }
        assert_eq!(e1.rewards(), e0.rewards());
    }
    // Different widths cannot be concatenated until padded alike.
    assert!(Dataset::concat(vec![pa.clone(), b.clone()]).is_err());
    let mut pb = b.clone();
    pb.pad_to(6, 2, Some(a.state_dim() + 3)).unwrap();
    let both = Dataset::concat(vec![pa.clone(), pb]).unwrap();
    assert_eq!(both.num_episodes(), a.num_episodes() + b.num_episodes());
    assert_eq!(
        both.num_transitions(),
        a.num_transitions() + b.num_transitions()
    );
    // Narrowing is an error.
    assert!(matches!(
        pa.pad_to(1, 2, None),
        Err(Error::BadDataset { .. })
    ));
    let _ = std::fs::remove_dir_all(&dir);
}
