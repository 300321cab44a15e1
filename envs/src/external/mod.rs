//! External environments: any Gymnasium environment as an orla instance.
//!
//! Three spec families name them, each with the environment's id first:
//! - `gym:ID,...` any Gymnasium id with a `Discrete` action space and `rgb_array` rendering
//!   (`gym:ALE/Pong-v5`, or `gym:module:Env-v0` to import the module that registers it); no gold
//!   objects.
//! - `ocatari:GAME,...` an Atari game through OCAtari (`ocatari:Pong`), with OCAtari's objects
//!   (read from the console's RAM) as the gold objects and their categories as types.
//! - `hackatari:GAME,modifs=A+B,...` the same through HackAtari's modified games.
//!
//! The environment runs in a Python process, `python -m orla.envserver SPEC` (the interpreter is
//! `ORLA_PYTHON`, default `python3`), spoken to over its stdin and stdout ([`protocol`]). Why a
//! child process rather than Python embedded through pyo3 or a server over Zenoh: the `orla`
//! binary does not link libpython (one binary for every machine, with or without Python), a
//! crashing or hanging emulator cannot take the actor down with it (its failure is an error that
//! names the process, [`process`]), every actor and evaluator owns its environment as it owns a
//! built-in one, so serial and distributed runs need nothing new. The process boundary costs about
//! 40 µs a step, against about 1.1 ms for a Pong step of four emulator frames
//! (docs/performance.md#external-environments).
//!
//! The preprocessing (frame skip with a max over the last two frames, no-op starts, sticky actions,
//! episodic life, nearest-neighbour resizing) is the server's, in `python/orla/atari.py`; its keys
//! are declared here so that a spec is checked before any process starts. Resizing is
//! nearest-neighbour on pixel centres so that colours stay exact (the extractor clusters colours)
//! and an object of at least the scale factor's size is never lost.
//!
//! External environments have no scripted oracle: the normalised score's upper end is the spec's
//! `best_return` (e.g. 21 for Pong), required where a run evaluates the instance.

pub mod process;
pub mod protocol;

use std::sync::Mutex;
use std::time::Duration;

use crate::info::DomainInfo;
use crate::{Env, EnvError, EnvSpec, Frame, FrameSize, GoldObject, ParamDoc, Rgb, SpecError, Step};

use self::process::ServerProcess;
use self::protocol::{decode_reply, max_reply_len, Hello, Observation, Reply, Request};

/// How a server is started and how long it may take to answer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Launch {
    /// The Python interpreter (`ORLA_PYTHON`, default `python3`).
    pub python: String,
    /// How long the server may take to send its hello (import Gymnasium, build the environment).
    pub start_timeout: Duration,
    /// How long one reset or step may take.
    pub step_timeout: Duration,
}

impl Launch {
    /// `ORLA_PYTHON` (default `python3`), 120 s to start, 60 s a step.
    pub fn from_env() -> Self {
        Self {
            python: std::env::var("ORLA_PYTHON").unwrap_or_else(|_| process::DEFAULT_PYTHON.to_string()),
            start_timeout: Duration::from_secs(120),
            step_timeout: Duration::from_secs(60),
        }
    }
}

const ID: ParamDoc = ParamDoc {
    key: "id",
    default: "",
    doc: "the environment (written first, without `id=`): a Gymnasium id, or an Atari game name",
};
const BEST_RETURN: ParamDoc = ParamDoc {
    key: "best_return",
    default: "",
    doc: "the return the normalised score calls 1 (there is no scripted oracle); required to evaluate",
};
const FRAMESKIP_1: ParamDoc = ParamDoc {
    key: "frameskip",
    default: "1",
    doc: "environment steps per agent step (the action repeated, rewards summed, the frame the max of the last two)",
};
const MAX_STEPS_ENV: ParamDoc = ParamDoc {
    key: "max_steps",
    default: "0",
    doc: "agent steps before the episode is truncated; 0 keeps the environment's own limit",
};

/// The keys the Atari families share.
macro_rules! atari_params {
    ($($extra:expr),*) => {
        &[
            ID,
            ParamDoc { key: "width", default: "96", doc: "frame width after resizing, a multiple of 16" },
            ParamDoc { key: "height", default: "128", doc: "frame height after resizing, a multiple of 16" },
            ParamDoc { key: "frameskip", default: "4", doc: "emulator frames per agent step (the action repeated, rewards summed, the frame the max of the last two)" },
            ParamDoc { key: "noop_max", default: "30", doc: "up to this many no-op steps after each reset (drawn from the episode's seed)" },
            ParamDoc { key: "sticky", default: "0.25", doc: "probability that the emulator repeats the previous action (ALE v5's default)" },
            ParamDoc { key: "episodic_life", default: "0", doc: "1: a lost life ends the episode (terminated) and the next reset only continues the game" },
            ParamDoc { key: "max_steps", default: "27000", doc: "agent steps before the episode is truncated (108k emulator frames at frameskip 4)" },
            ParamDoc { key: "hide", default: "", doc: "OCAtari categories left out of the gold objects, joined by `+` (e.g. Enemy); the frames are unchanged, so this asks which objects a gold-graph policy reads" },
            BEST_RETURN,
            $($extra),*
        ]
    };
}

/// `gym:ID`: any Gymnasium environment.
pub static GYM: DomainInfo = DomainInfo {
    name: "gym",
    summary: "any Gymnasium environment with Discrete actions and rgb_array frames, run in a Python process",
    action_names: &[],
    type_names: &[],
    agent_type: 0,
    sprites: &[],
    background: Rgb([0, 0, 0]),
    params: &[
        ID,
        ParamDoc {
            key: "width",
            default: "96",
            doc: "frame width after resizing, a multiple of 16",
        },
        ParamDoc {
            key: "height",
            default: "96",
            doc: "frame height after resizing, a multiple of 16",
        },
        FRAMESKIP_1,
        MAX_STEPS_ENV,
        BEST_RETURN,
    ],
    train_suite: &[],
    test_suite: &[],
};

/// `ocatari:GAME`: an Atari game with OCAtari's objects.
pub static OCATARI: DomainInfo = DomainInfo {
    name: "ocatari",
    summary: "an Atari game through OCAtari, its RAM-read objects as gold, run in a Python process",
    action_names: &[],
    type_names: &[],
    agent_type: 0,
    sprites: &[],
    background: Rgb([0, 0, 0]),
    params: atari_params!(),
    train_suite: &[],
    test_suite: &[],
};

/// `hackatari:GAME,modifs=...`: a modified Atari game with OCAtari's objects.
pub static HACKATARI: DomainInfo = DomainInfo {
    name: "hackatari",
    summary: "a HackAtari variant of an Atari game (modifs=a+b), OCAtari's objects as gold, run in a Python process",
    action_names: &[],
    type_names: &[],
    agent_type: 0,
    sprites: &[],
    background: Rgb([0, 0, 0]),
    params: atari_params!(ParamDoc {
        key: "modifs",
        default: "",
        doc: "HackAtari modifications joined by `+` (e.g. lazy_enemy+up_drift)",
    }),
    train_suite: &[],
    test_suite: &[],
};

/// An instance whose environment runs in an `orla.envserver` process.
pub struct ExternalEnv {
    spec: EnvSpec,
    text: String,
    info: &'static DomainInfo,
    size: FrameSize,
    server: ServerProcess,
    step_timeout: Duration,
    /// Set by the first failed exchange: the server's state is unknown after it (a late reply
    /// would answer the wrong request), so every later call gets the same error.
    failed: Option<String>,
    frame: Frame,
    objects: Vec<GoldObject>,
    best_return: Option<f64>,
    steps: u32,
    running: bool,
}

impl ExternalEnv {
    /// Start the server for `spec` as [`Launch::from_env`] says and read its hello.
    pub fn start(spec: &EnvSpec) -> Result<Self, SpecError> {
        Self::start_with(spec, &Launch::from_env())
    }

    /// Start the server for `spec` as `launch` says and read its hello.
    pub fn start_with(spec: &EnvSpec, launch: &Launch) -> Result<Self, SpecError> {
        let params = spec.params();
        let size = params.frame_size()?;
        check_values(spec)?;
        let best_return = match params.raw("best_return") {
            None => None,
            Some(_) => Some(f64::from(params.float("best_return", 0.0, -1e9, 1e9)?)),
        };
        let text = spec.to_string();
        let start_error = |reason: String| SpecError::Start {
            spec: text.clone(),
            reason,
        };
        let mut server = ServerProcess::spawn(&launch.python, &text, max_reply_len(size)).map_err(start_error)?;
        let body = server.receive(launch.start_timeout).map_err(start_error)?;
        let hello = match decode_reply(&body, size, 0) {
            Ok(Reply::Hello(hello)) => hello,
            Ok(Reply::Error(e)) => return Err(start_error(server.failure(&format!("the server refused: {e}")))),
            Ok(Reply::Observation(_)) => return Err(start_error("an observation came before the hello".into())),
            Err(e) => return Err(start_error(server.failure(&e))),
        };
        hello
            .validate(size)
            .map_err(|e| start_error(format!("bad hello: {e}")))?;
        let info = leaked_info(spec.domain().info(), &hello);
        Ok(Self {
            spec: spec.clone(),
            text,
            info,
            size,
            server,
            step_timeout: launch.step_timeout,
            failed: None,
            frame: Frame::new(size),
            objects: Vec::new(),
            best_return,
            steps: 0,
            running: false,
        })
    }

    fn exchange(&mut self, request: Request) -> Result<Observation, EnvError> {
        let result = match &self.failed {
            Some(reason) => Err(format!("failed earlier: {reason}")),
            None => self.try_exchange(request),
        };
        result.map_err(|reason| {
            self.failed.get_or_insert_with(|| reason.clone());
            EnvError::External {
                spec: self.text.clone(),
                reason,
            }
        })
    }

    fn try_exchange(&mut self, request: Request) -> Result<Observation, String> {
        self.server.send(request)?;
        let body = self.server.receive(self.step_timeout)?;
        match decode_reply(&body, self.size, self.info.type_names.len()) {
            Ok(Reply::Observation(o)) => Ok(o),
            Ok(Reply::Error(e)) => Err(self.server.failure(&format!("the environment raised: {e}"))),
            Ok(Reply::Hello(_)) => Err("a second hello".into()),
            Err(e) => Err(format!("a reply out of protocol: {e}")),
        }
    }

    fn take(&mut self, o: Observation) {
        self.frame.data_mut().copy_from_slice(&o.frame);
        self.objects = o.objects;
    }
}

impl Env for ExternalEnv {
    fn info(&self) -> &'static DomainInfo {
        self.info
    }

    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn frame_size(&self) -> FrameSize {
        self.size
    }

    fn reset(&mut self, seed: u64) -> Result<(), EnvError> {
        self.running = false;
        let o = self.exchange(Request::Reset(seed))?;
        self.take(o);
        self.steps = 0;
        self.running = true;
        Ok(())
    }

    fn step(&mut self, action: usize) -> Result<Step, EnvError> {
        let domain = self.info.name;
        if !self.running {
            return Err(EnvError::NotRunning { domain });
        }
        let num_actions = self.info.action_names.len();
        if action >= num_actions {
            return Err(EnvError::InvalidAction {
                domain,
                action,
                num_actions,
            });
        }
        self.running = false;
        let o = self.exchange(Request::Step(action as u32))?;
        let step = Step {
            reward: o.reward,
            terminated: o.terminated,
            truncated: o.truncated,
        };
        self.take(o);
        self.steps = self.steps.saturating_add(1);
        self.running = !step.done();
        Ok(step)
    }

    fn steps(&self) -> u32 {
        self.steps
    }

    fn objects(&self, out: &mut Vec<GoldObject>) {
        out.extend_from_slice(&self.objects);
    }

    fn oracle_action(&mut self) -> Option<usize> {
        None
    }

    fn best_return(&self) -> Option<f64> {
        self.best_return
    }

    fn render(&self, frame: &mut Frame) {
        frame.data_mut().copy_from_slice(self.frame.data());
    }
}

/// Check every value the server will read, so a bad one is refused before any process starts.
fn check_values(spec: &EnvSpec) -> Result<(), SpecError> {
    let p = spec.params();
    p.int("frameskip", 1, 1, 64)?;
    p.int("max_steps", 0, 0, 100_000_000)?;
    if spec.domain() != crate::Domain::Gym {
        p.int("noop_max", 0, 0, 10_000)?;
        p.float("sticky", 0.0, 0.0, 1.0)?;
        p.choice("episodic_life", 0, &["0", "1"])?;
    }
    let name = |m: &str| !m.is_empty() && m.chars().all(|c| c.is_ascii_alphanumeric() || c == '_');
    if let Some(modifs) = p.raw("modifs") {
        if !modifs.split('+').all(name) {
            return Err(p.reject("modifs", "modification names (letters, digits, `_`) joined by `+`"));
        }
    }
    if let Some(hide) = p.raw("hide").filter(|h| !h.is_empty()) {
        if !hide.split('+').all(name) {
            return Err(p.reject("hide", "OCAtari category names (letters, digits, `_`) joined by `+`"));
        }
    }
    Ok(())
}

/// The description of one external environment: its family's, with the actions and types its
/// server announced. Leaked once per distinct description (a process builds a handful), because
/// every part of orla holds a domain's description as `&'static`.
fn leaked_info(family: &'static DomainInfo, hello: &Hello) -> &'static DomainInfo {
    static KNOWN: Mutex<Vec<&'static DomainInfo>> = Mutex::new(Vec::new());
    let agent_type = hello.agent_type.unwrap_or(0);
    let same = |i: &DomainInfo| {
        i.name == family.name
            && i.agent_type == agent_type
            && i.action_names.iter().eq(hello.action_names.iter())
            && i.type_names.iter().eq(hello.type_names.iter())
    };
    let mut known = KNOWN.lock().unwrap_or_else(|p| p.into_inner());
    if let Some(info) = known.iter().find(|i| same(i)) {
        return info;
    }
    let names = |v: &[String]| -> &'static [&'static str] {
        let leaked: Vec<&'static str> = v.iter().map(|s| &*Box::leak(s.clone().into_boxed_str())).collect();
        Box::leak(leaked.into_boxed_slice())
    };
    let info: &'static DomainInfo = Box::leak(Box::new(DomainInfo {
        name: family.name,
        summary: family.summary,
        action_names: names(&hello.action_names),
        type_names: names(&hello.type_names),
        agent_type,
        sprites: family.sprites,
        background: family.background,
        params: family.params,
        train_suite: family.train_suite,
        test_suite: family.test_suite,
    }));
    known.push(info);
    info
}
