//! `/sim/joints` carries the simulator's joint states: for every task, the names are the MJCF's
//! hinge and slide joints, and every logged step's positions, velocities and efforts are those
//! of an independent replay of the episode's actions on a fresh environment (qpos, qvel,
//! qfrc_actuator), on the log's display grid.

use foxglove::messages::JointStates;
use foxglove::Decode;
use sim::Env;
use train::log_observer::LogObserver;
use train::sim_task::SimTask;
use train::task::{ActionNoise, EpisodeSpec, NoiseSeq, Task};
use train::trainer::{EpisodeInfo, Observer};
use train::{Method, TrainConfig};

use episode_log::messages::{grid, POSE_RESOLUTION, VALUE_RESOLUTION};

#[test]
fn logged_joint_states_are_the_simulators_for_every_task() {
    let dir = std::env::temp_dir().join(format!("offbpg-joints-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    // the reach task has no built-in model: it runs on the arm7 MJCF
    let arm7 = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/arm7.xml");
    for (env, model) in [
        ("reacher", None),
        ("pendulum", None),
        ("arm7", None),
        ("reach", Some(arm7.as_path())),
    ] {
        let mut cfg = TrainConfig::defaults(env, Method::Mc).unwrap();
        cfg.set("log_every", 1).unwrap();
        // every step's joint states, to compare each with the simulator's
        cfg.set("log_joints_every", 1).unwrap();
        let task = SimTask::load(
            env,
            model,
            &cfg.task.features,
            cfg.task.reward_timing,
            &cfg.task.tip_site,
        )
        .unwrap();
        let scene = task.scene(true);
        assert!(!scene.joints.is_empty(), "{env}: no joints");
        let (act, feat) = (task.action_dim(), task.feature_dim());
        let spec = EpisodeSpec {
            start_seed: 11,
            weights: vec![0.0; act * feat],
            class: policy::ControllerClass::Linear,
            noise: Some(ActionNoise {
                std: vec![0.7; act],
                eps: NoiseSeq::Seeded(3),
            }),
            record: true,
        };
        let ep = task.run(&spec).unwrap();
        let trace = ep.trace.clone().unwrap();
        let nj = scene.joints.len();

        // the same actions on a fresh environment, read from mjData directly
        let kind = sim::TaskKind::ALL
            .into_iter()
            .find(|k| k.name() == env)
            .unwrap();
        let st = sim::Task::with_tip_site(kind, model, &cfg.task.tip_site)
            .unwrap()
            .with_reward_timing(cfg.task.reward_timing);
        let mut e = st.make_env().unwrap();
        e.reset(spec.start_seed).unwrap();
        let joints = st.model().scalar_joints();
        assert_eq!(
            joints.iter().map(|j| j.name.clone()).collect::<Vec<_>>(),
            scene.joints,
            "{env}"
        );
        let mut expect = Vec::new();
        for t in 0..ep.length {
            e.step(&trace.actions[t * act..(t + 1) * act]).unwrap();
            let d = e.data();
            let row: Vec<[f64; 3]> = joints
                .iter()
                .map(|j| [d.qpos()[j.qpos], d.qvel()[j.dof], d.qfrc_actuator()[j.dof]])
                .collect();
            expect.push(row);
        }
        assert!(
            expect.iter().flatten().any(|r| r[2] != 0.0),
            "{env}: the actuators never pushed"
        );
        assert!(
            expect.iter().flatten().any(|r| r[1] != 0.0),
            "{env}: nothing moved"
        );

        let path = dir.join(format!("{env}.mcap"));
        let mut log = LogObserver::create(
            &path,
            &cfg,
            None,
            &task.log_metadata(),
            scene.clone(),
            task.dt(),
            0,
        )
        .unwrap();
        let info = EpisodeInfo {
            episode: 0,
            iteration: 0,
            active: false,
            start_ns: 0,
            dt: task.dt(),
        };
        log.episode(&info, &ep).unwrap();
        log.finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let states: Vec<JointStates> = mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(|m| m.unwrap())
            .filter(|m| m.channel.topic == "/sim/joints")
            .map(|m| JointStates::decode(&m.data[..]).unwrap())
            .collect();
        assert_eq!(states.len(), ep.length, "{env}: one message per step");
        for (t, (msg, row)) in states.iter().zip(&expect).enumerate() {
            assert_eq!(msg.joints.len(), nj);
            for (j, (js, want)) in msg.joints.iter().zip(row).enumerate() {
                assert_eq!(js.name, scene.joints[j]);
                let got = [
                    js.position.unwrap(),
                    js.velocity.unwrap(),
                    js.effort.unwrap(),
                ];
                let want = [
                    grid(want[0], POSE_RESOLUTION),
                    grid(want[1], VALUE_RESOLUTION),
                    grid(want[2], VALUE_RESOLUTION),
                ];
                assert_eq!(got, want, "{env} step {t} joint {}", js.name);
            }
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
