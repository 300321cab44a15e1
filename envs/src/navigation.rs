//! Navigation (paper §4.2.1): reach a goal on a grid from its centre.
//!
//! Rules. An `grid`×`grid` board (11×11 in the paper) with a robot and a goal. The robot always
//! starts at the centre cell (5, 5). Each step costs −1; the step that reaches the goal gives 0 and
//! ends the episode (terminated). An episode is cut (truncated) after `max_steps` steps.
//!
//! Choices where the paper is silent:
//! - Actions: `up`, `down`, `left`, `right`; a move into the border leaves the robot in place.
//! - Step limit: 100 (`max_steps`), enough for the oracle's longest path (10) ten times over.
//! - Goals: `goal=near` (training) samples the goal uniformly from the cells within ±2 of the centre
//!   on both axes, other than the centre (24 cells, at most 4 steps away); `goal=any` (test) samples
//!   it from all other cells (up to 10 steps away); `goal=X:Y` fixes it, which is how the goal
//!   coverage map of the paper's Figure 4 places it on each of the 120 other cells in turn
//!   ([`coverage_specs`]).
//! - Drawing: the board fills the largest square of whole cells that fits the frame, centred
//!   (4-px cells with a 2-px margin at 48×48); the robot is a blue square filling its cell, the goal a
//!   green disc filling its cell, on a dark grey background; no grid lines.

use rand::{Rng, SeedableRng};

use crate::info::FRAME_PARAMS;
use crate::{
    BBox, DomainInfo, Env, EnvError, EnvSpec, FrameSize, GoldObject, ParamDoc, Rgb, Shape, SpecError, Sprite, Step,
};

/// Type ids of Navigation's objects.
pub mod types {
    /// The robot the agent moves.
    pub const ROBOT: u8 = 0;
    /// The goal cell.
    pub const GOAL: u8 = 1;
}

/// The static description of Navigation.
pub static NAVIGATION: DomainInfo = DomainInfo {
    name: "navigation",
    summary: "reach a goal from the centre of an 11x11 grid; train on goals within 2 cells, test anywhere",
    action_names: &["up", "down", "left", "right"],
    type_names: &["robot", "goal"],
    agent_type: types::ROBOT,
    sprites: &[
        Sprite {
            color: Rgb([60, 120, 255]),
            shape: Shape::Rect,
        },
        Sprite {
            color: Rgb([40, 200, 80]),
            shape: Shape::Disc,
        },
    ],
    background: Rgb([24, 24, 24]),
    params: &[
        FRAME_PARAMS[0],
        FRAME_PARAMS[1],
        ParamDoc {
            key: "grid",
            default: "11",
            doc: "board side in cells, odd, 5..=21; the robot starts at the centre",
        },
        ParamDoc {
            key: "goal",
            default: "near",
            doc: "near (within 2 cells of the centre on both axes), any (any other cell), or X:Y (fixed)",
        },
        ParamDoc {
            key: "max_steps",
            default: "100",
            doc: "steps before the episode is truncated",
        },
    ],
    train_suite: &["navigation:goal=near"],
    test_suite: &["navigation:goal=any"],
};

/// Radius of the training goal region around the centre (the paper's 5±2).
pub const NEAR_RADIUS: i32 = 2;

/// How the goal is placed at each reset.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GoalPlacement {
    /// Uniform over the cells within [`NEAR_RADIUS`] of the centre, other than the centre.
    Near,
    /// Uniform over all cells other than the centre.
    Any,
    /// Always this cell.
    Fixed(i32, i32),
}

/// A Navigation instance.
pub struct Navigation {
    spec: EnvSpec,
    size: FrameSize,
    grid: i32,
    placement: GoalPlacement,
    max_steps: u32,
    robot: (i32, i32),
    goal: (i32, i32),
    steps: u32,
    running: bool,
}

impl Navigation {
    /// Build from a `navigation:...` spec.
    pub fn new(spec: &EnvSpec) -> Result<Self, SpecError> {
        let p = spec.params();
        let size = p.frame_size()?;
        let grid = p.int("grid", 11, 5, 21)? as i32;
        if grid % 2 == 0 {
            return Err(p.reject("grid", "an odd number in 5..=21"));
        }
        let max_steps = p.int("max_steps", 100, 1, 100_000)? as u32;
        let placement = match p.raw("goal").unwrap_or("near") {
            "near" => GoalPlacement::Near,
            "any" => GoalPlacement::Any,
            xy => {
                let expected = format!("near, any, or X:Y with 0 <= X, Y < {grid}, not the centre");
                let parsed = xy
                    .split_once(':')
                    .and_then(|(x, y)| Some((x.parse::<i32>().ok()?, y.parse::<i32>().ok()?)));
                match parsed {
                    Some((x, y))
                        if (0..grid).contains(&x) && (0..grid).contains(&y) && (x, y) != (grid / 2, grid / 2) =>
                    {
                        GoalPlacement::Fixed(x, y)
                    }
                    _ => return Err(p.reject("goal", &expected)),
                }
            }
        };
        let centre = grid / 2;
        Ok(Self {
            spec: spec.clone(),
            size,
            grid,
            placement,
            max_steps,
            robot: (centre, centre),
            goal: (centre + 1, centre),
            steps: 0,
            running: false,
        })
    }

    /// The robot's cell `(x, y)`.
    pub fn robot(&self) -> (i32, i32) {
        self.robot
    }

    /// The goal's cell `(x, y)`.
    pub fn goal(&self) -> (i32, i32) {
        self.goal
    }

    /// The board side in cells.
    pub fn grid(&self) -> i32 {
        self.grid
    }

    fn cell_box(&self, (x, y): (i32, i32)) -> BBox {
        grid_cell_box(self.size, self.grid, x, y)
    }
}

/// The pixel box of cell `(x, y)` of a `grid`-cell board drawn as the largest centred square of
/// whole cells in `size` (shared by the grid domains).
pub(crate) fn grid_cell_box(size: FrameSize, grid: i32, x: i32, y: i32) -> BBox {
    let cell = (size.width.min(size.height) as i32 / grid).max(1);
    let off_x = (size.width as i32 - cell * grid) / 2;
    let off_y = (size.height as i32 - cell * grid) / 2;
    let x0 = (off_x + x * cell) as f32;
    let y0 = (off_y + y * cell) as f32;
    BBox {
        x0,
        y0,
        x1: x0 + cell as f32,
        y1: y0 + cell as f32,
    }
}

/// The move of each action, `(dx, dy)` with y growing downward (shared by the grid domains).
pub(crate) const MOVES: [(i32, i32); 4] = [(0, -1), (0, 1), (-1, 0), (1, 0)];

/// The action that moves one step along a shortest (Manhattan) path from `from` to `to`: the axis
/// with the larger distance first, x on ties.
pub(crate) fn toward(from: (i32, i32), to: (i32, i32)) -> usize {
    let (dx, dy) = (to.0 - from.0, to.1 - from.1);
    if dx.abs() >= dy.abs() && dx != 0 {
        if dx > 0 {
            3
        } else {
            2
        }
    } else if dy > 0 {
        1
    } else {
        0
    }
}

impl Env for Navigation {
    fn info(&self) -> &'static DomainInfo {
        &NAVIGATION
    }

    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn frame_size(&self) -> FrameSize {
        self.size
    }

    fn reset(&mut self, seed: u64) -> Result<(), EnvError> {
        let mut rng = rand::rngs::SmallRng::seed_from_u64(seed);
        let c = self.grid / 2;
        self.robot = (c, c);
        self.goal = match self.placement {
            GoalPlacement::Fixed(x, y) => (x, y),
            GoalPlacement::Near | GoalPlacement::Any => {
                let r = if self.placement == GoalPlacement::Near {
                    NEAR_RADIUS
                } else {
                    c
                };
                loop {
                    let g = (rng.random_range(c - r..=c + r), rng.random_range(c - r..=c + r));
                    if g != self.robot {
                        break g;
                    }
                }
            }
        };
        self.steps = 0;
        self.running = true;
        Ok(())
    }

    fn step(&mut self, action: usize) -> Result<Step, EnvError> {
        if !self.running {
            return Err(EnvError::NotRunning {
                domain: NAVIGATION.name,
            });
        }
        let &(dx, dy) = MOVES.get(action).ok_or(EnvError::InvalidAction {
            domain: NAVIGATION.name,
            action,
            num_actions: MOVES.len(),
        })?;
        self.robot = (
            (self.robot.0 + dx).clamp(0, self.grid - 1),
            (self.robot.1 + dy).clamp(0, self.grid - 1),
        );
        self.steps += 1;
        let terminated = self.robot == self.goal;
        let truncated = !terminated && self.steps >= self.max_steps;
        self.running = !(terminated || truncated);
        Ok(Step {
            reward: if terminated { 0.0 } else { -1.0 },
            terminated,
            truncated,
        })
    }

    fn steps(&self) -> u32 {
        self.steps
    }

    fn objects(&self, out: &mut Vec<GoldObject>) {
        out.push(GoldObject::new(types::GOAL, self.cell_box(self.goal)));
        out.push(GoldObject::new(types::ROBOT, self.cell_box(self.robot)));
    }

    fn oracle_action(&mut self) -> Option<usize> {
        Some(self.scripted_oracle())
    }
}

impl Navigation {
    /// The scripted oracle's action in the current state (it reads the gold state).
    fn scripted_oracle(&mut self) -> usize {
        toward(self.robot, self.goal)
    }
}

/// One cell of the goal-coverage map: the goal's cell and the spec that places it there.
pub type CoverageCell = ((i32, i32), EnvSpec);

/// The 120 specs (for an 11×11 board) that place the goal on every cell but the start, in row order:
/// the goal-coverage map of the paper's Figure 4.
pub fn coverage_specs(base: &EnvSpec) -> Result<Vec<CoverageCell>, SpecError> {
    let grid = Navigation::new(base)?.grid;
    let c = grid / 2;
    let mut out = Vec::new();
    for y in 0..grid {
        for x in 0..grid {
            if (x, y) != (c, c) {
                out.push(((x, y), base.with("goal", &format!("{x}:{y}"))?));
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::make_str;

    fn nav(spec: &str) -> Navigation {
        Navigation::new(&EnvSpec::parse(spec).unwrap()).unwrap()
    }

    #[test]
    fn reaching_the_goal_gives_zero_and_ends() {
        let mut env = nav("navigation:goal=7:5");
        env.reset(0).unwrap();
        assert_eq!(env.robot(), (5, 5));
        let s = env.step(3).unwrap();
        assert_eq!((s.reward, s.done()), (-1.0, false));
        let s = env.step(3).unwrap();
        assert_eq!((s.reward, s.terminated, s.truncated), (0.0, true, false));
        assert!(matches!(env.step(0), Err(EnvError::NotRunning { .. })));
    }

    #[test]
    fn walls_hold_the_robot_and_the_step_limit_truncates() {
        let mut env = nav("navigation:goal=0:0,max_steps=8");
        env.reset(1).unwrap();
        let mut last = None;
        for _ in 0..8 {
            last = Some(env.step(1).unwrap()); // down, into the bottom wall
        }
        assert_eq!(env.robot(), (5, 10));
        let s = last.unwrap();
        assert!(s.truncated && !s.terminated);
        assert!(matches!(env.step(9), Err(EnvError::NotRunning { .. })));
        env.reset(1).unwrap();
        assert!(matches!(env.step(4), Err(EnvError::InvalidAction { action: 4, .. })));
    }

    #[test]
    fn training_goals_stay_near_and_test_goals_go_far() {
        let mut near = nav("navigation:goal=near");
        let mut any = nav("navigation:goal=any");
        let mut far_seen = false;
        for seed in 0..2000 {
            near.reset(seed).unwrap();
            let (x, y) = near.goal();
            assert!((x - 5).abs() <= 2 && (y - 5).abs() <= 2 && (x, y) != (5, 5));
            any.reset(seed).unwrap();
            let (x, y) = any.goal();
            assert!((0..11).contains(&x) && (0..11).contains(&y) && (x, y) != (5, 5));
            far_seen |= (x - 5).abs() + (y - 5).abs() > 4;
        }
        assert!(far_seen);
    }

    #[test]
    fn oracle_walks_a_shortest_path_from_the_centre() {
        let base = EnvSpec::parse("navigation").unwrap();
        let cover = coverage_specs(&base).unwrap();
        assert_eq!(cover.len(), 120);
        for ((x, y), spec) in cover {
            let mut env = make_str(&spec.to_string()).unwrap();
            let r = crate::baseline::episode_return(env.as_mut(), crate::baseline::Baseline::Oracle, 0).unwrap();
            let d = (x - 5).abs() + (y - 5).abs();
            assert_eq!(r, -f64::from(d - 1), "goal {x}:{y}");
        }
    }

    #[test]
    fn bad_goals_are_refused_with_the_value() {
        for bad in [
            "navigation:goal=5:5",
            "navigation:goal=11:0",
            "navigation:goal=far",
            "navigation:grid=10",
        ] {
            let e = Navigation::new(&EnvSpec::parse(bad).unwrap()).err().unwrap();
            assert!(matches!(e, SpecError::BadValue { .. }), "{bad}: {e}");
        }
    }

    #[test]
    fn board_is_centred_with_whole_cells() {
        let env = nav("navigation");
        let b = env.cell_box((0, 0));
        assert_eq!((b.x0, b.y0, b.x1, b.y1), (2.0, 2.0, 6.0, 6.0));
        let b = env.cell_box((10, 10));
        assert_eq!((b.x1, b.y1), (46.0, 46.0));
    }
}
