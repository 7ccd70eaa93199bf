//! A PostgreSQL server killed (SIGKILL) and restarted under a running study, and a server that
//! stays down: on a throw-away server of the test's own (`tools/pg.sh`, its own port and data
//! folder), so the shared test server is not disturbed.

use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use super::{Direction, Outcome, ParamsExt, SearchSpace, Study, StudyError, StudyOptions, TpeSettings, TrialState};
use crate::store::testing::{pg_url, skipped};
use crate::store::{DbError, Location, RetryPolicy};

struct Server {
    port: String,
    dir: String,
}

impl Server {
    fn run(&self, cmd: &str) -> String {
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/pg.sh");
        let out = std::process::Command::new(script)
            .arg(cmd)
            .env("CHECKUP_PG_PORT", &self.port)
            .env("CHECKUP_PG_DIR", &self.dir)
            .output()
            .unwrap();
        assert!(out.status.success(), "pg.sh {cmd}: {}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8(out.stdout).unwrap().trim().to_owned()
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.run("wipe");
    }
}

fn open(at: &Location, options: StudyOptions) -> Result<Study, StudyError> {
    Study::open_at(at, "outage", &SearchSpace::paper(), Direction::Maximize, TpeSettings::with_seed(5), options)
}

#[test]
fn a_killed_and_restarted_server_loses_no_finished_trial_and_a_dead_one_is_a_clear_error() {
    if pg_url().is_none() {
        skipped("a_killed_and_restarted_server_loses_no_finished_trial_and_a_dead_one_is_a_clear_error");
        return;
    }
    let pid = std::process::id();
    let server = Server { port: (55000 + pid % 1000).to_string(), dir: format!("/tmp/checkup-pg-outage-{pid}") };
    let at = Location::parse(&server.run("start")).unwrap();
    let retry = RetryPolicy {
        retry_for: Duration::from_secs(60),
        first_pause: Duration::from_millis(100),
        max_pause: Duration::from_millis(500),
    };
    let options = StudyOptions { heartbeat_timeout: Some(Duration::from_secs(30)), retry, ..Default::default() };
    const N: usize = 16;
    let ended = Arc::new(Mutex::new(Vec::new()));
    let watcher = open(&at, options).unwrap();
    let workers: Vec<_> = (0..2)
        .map(|_| {
            let (at, ended) = (at.clone(), ended.clone());
            std::thread::spawn(move || {
                let s = open(&at, options).unwrap();
                s.optimize(
                    N,
                    0,
                    |_, t| {
                        std::thread::sleep(Duration::from_millis(150));
                        Ok::<_, String>(Outcome::Complete {
                            value: t.params.get_f64("kl_weight").unwrap(),
                            attrs: serde_json::Value::Null,
                        })
                    },
                    &mut |t| ended.lock().unwrap().push((t.number, t.state, t.value)),
                )
            })
        })
        .collect();
    let t0 = Instant::now();
    while watcher.counts().unwrap().complete < 4 {
        assert!(t0.elapsed() < Duration::from_secs(60));
        std::thread::sleep(Duration::from_millis(20));
    }
    server.run("kill");
    std::thread::sleep(Duration::from_millis(1500));
    server.run("start");
    for w in workers {
        let sum = w.join().unwrap().expect("the workers ride out the outage");
        assert_eq!(sum.failed, 0, "{sum:?}");
    }
    let trials = watcher.trials().unwrap();
    let c = watcher.counts().unwrap();
    // A claim whose commit went through while its reply was lost leaves a RUNNING trial
    // nobody works on (cleared by the heartbeat timeout later); it can only be the last.
    assert!(c.complete == N && c.running == 0 || c.complete == N - 1 && c.running == 1, "{c:?}");
    assert_eq!(c.failed, 0);
    assert!(trials.iter().enumerate().all(|(i, t)| t.number == i as u64));
    for (number, state, value) in ended.lock().unwrap().iter() {
        let t = &trials[*number as usize];
        assert_eq!((t.state, t.value), (*state, *value), "finished trial #{number} is kept as it was reported");
        assert_eq!(*state, TrialState::Complete);
    }

    // The connection lost for longer than the retry time: the call fails and says so.
    let short = StudyOptions { retry: RetryPolicy { retry_for: Duration::from_secs(1), ..retry }, ..options };
    let s = open(&at, short).unwrap();
    server.run("stop");
    let e = s.ask(None).unwrap_err();
    assert!(matches!(e, StudyError::Db { source: DbError::Lost { .. }, .. }), "{e}");
    assert!(e.to_string().contains("not regained in"), "{e}");
    // A server that is down at start: a clear error at once, naming it.
    let t0 = Instant::now();
    let e = open(&at, options).unwrap_err().to_string();
    assert!(e.contains(&format!("127.0.0.1:{}", server.port)) && e.contains("connect"), "{e}");
    assert!(t0.elapsed() < Duration::from_secs(15));
}
