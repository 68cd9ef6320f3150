"""The OpenAI-compatible VLM backend: scene parsing, propose, judge, refine, and the motion-note passes.

`OpenAIBackend` implements `PlannerBackend` (propose / judge / refine) and carries a `VLMSceneParser` (the twin's
`SceneParser` protocol) as `scene_parser`, which the planner's RECONSTRUCT uses. Every call fills a prompt file
(planner/prompts/*.txt, ours; the scene parse uses the paper's twin/prompts/scene_parse.txt), sends it with its
images through `planner.chat.ChatClient` and validates the reply against the matching schema file; replies that
pass the schema but not the planner's own checks (a plan for the wrong substage, a primitive the substage does
not allow, a MOVE without a target, a target under the table) are sent back with the problem, like a schema
violation. Every attempt is a `VLMCall` record (`take_calls()`), written to the trial log by the trial runner.

What each call sees, as the paper's appendix "Details on Real-Sim-Real Model Predictive Control" describes it,
except where noted:
* scene parse: the paper's prompt with the keyframe stills, then our `locate` call on the 0 % still (the slot
  on the five-point grid, the kind and size estimates: the scene parse's `vptwin` block);
* propose: the motion note, reminder, the substage's primitives, waypoint rules and local test, slot metres,
  fingertip and object positions, the current image (not yet: the teleop strip and a seed-0 render);
* judge: the substage's test, the current image, the predicted stills at 0..100 %, the seed-0 simulation
  window at 0 / 50 / 100 % (when rendered) and the seed-0 state as numbers;
* refine: the propose context, the failed plan, feedback and history, and the failed candidate's stills;
* `write_motion_note` / `write_substages`: the two cached passes over teleop stills (prompts motion_note.txt,
  substages.txt); the returned documents are not yet turned into `planner.notes.MotionNote` data (the planner
  runs on the note `planner.derive` derives from the recorded demonstrations).
"""

from __future__ import annotations

import json

import numpy as np

from vptwin_rt.errors import VPTwinError
from vptwin_rt.planner.backend import (
    PROMPTS,
    SCHEMAS,
    WHOLE_SKILL,
    JudgeRequest,
    ProposeRequest,
    RefineRequest,
    Verdict,
    stages_of,
)
from vptwin_rt.planner.chat import ChatClient, ChatConfig
from vptwin_rt.planner.notes import MotionNote, heading_frame
from vptwin_rt.planner.skills import SceneContext, SymbolicPlan, Waypoint
from vptwin_rt.twin import perception as P
from vptwin_rt.twin import ranges as R
from vptwin_rt.world import ik as ikm
from vptwin_rt.world import rig
from vptwin_rt.world.families import get_family

PITCH_SWEEP_DEG = tuple(range(60, -1, -10))  # wrist pitches tried when a plan gives none
PRIMITIVES = ("MOVE", "GRIP", "RELEASE", "HOLD", "HOME")
FAILURE_CODES = ("object_disturbed", "missed_object", "not_moved", "misplaced", "tipped_over", "not_released",
                 "not_withdrawn")  # planner.judge's codes
SIM_WINDOW = (0.0, 0.5, 1.0)  # seed-0 simulation frames shown to JUDGE
STATE_AT = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)
WORKSPACE_M = 1.0  # |x|, |y| of a plausible TCP target (the table is 1.2 x 0.8 m)


def _vec(v) -> str:
    return "[" + ", ".join(f"{float(x):.3f}" for x in np.asarray(v).ravel()) + "]"


def scene_client(config: ChatConfig) -> ChatClient:
    """A chat client for scene parsing alone (`vptwin rollouts --setting vlm-authored --backend openai`)."""
    return ChatClient(config, f"openai/{config.model}", PROMPTS["system"], PROMPTS["retry"])


class VLMSceneParser:
    """`SceneParser` over a VLM: the paper's scene-parse prompt, then our locate call for the `vptwin` block."""

    def __init__(self, client: ChatClient):
        self.client = client

    def take_calls(self) -> list:
        """The VLMCall records since the last take (one per attempt), for the log the parse belongs to."""
        return self.client.take_calls()

    def parse(self, stills: dict[float, np.ndarray], family_hint: str | None = None) -> dict:
        if 0.0 not in stills:
            raise VPTwinError("scene parse needs the 0 % still")
        content: list = [P.PROMPTS["scene_parse"], "Image 01 (0 %):", stills[0.0]]
        for f in sorted(k for k in stills if k > 0):
            content += [f"Image 01 at {f * 100:.0f} % (a later still of the same episode):", stills[f]]
        doc = self.client.ask("scene_parse", content, P.SCHEMAS["scene_parse"], "scene_parse.json")
        ids = [o["id"] for o in doc["objects"]]
        kinds = P.FAMILY_KINDS.get(family_hint or "", ())
        hint = f'The task is "{family_hint}": expect exactly these kinds: {", ".join(kinds)}.' if kinds else ""
        keys = [k for k in R.VLM_RANGES if not kinds or k.split(".")[0] in kinds]
        prompt = PROMPTS["locate"].format(
            slots="\n".join(f"  {name}: {_vec(xy)}" for name, xy in rig.MARKERS.items()),
            objects="; ".join(f'{o["id"]}: {o["appearance"]}' for o in doc["objects"]) or "none",
            kinds_hint=hint,
            estimate_keys="\n".join(f"  {k}: {R.VLM_RANGES[k].low:g}..{R.VLM_RANGES[k].high:g}" for k in keys))

        def check(loc: dict) -> list[str]:
            found = [o["kind"] for o in loc["objects"]]
            out = [f"$.objects: kind {k!r} is missing (the task has {', '.join(kinds)})" for k in kinds
                   if k not in found]
            out += [f"$.objects[{i}].estimates.{k}: not one of the keys asked for" for i, o in enumerate(loc["objects"])
                    for k in o.get("estimates", {}) if k not in R.VLM_RANGES]
            return out

        loc = self.client.ask("locate", [prompt, stills[0.0]], SCHEMAS["locate"], "locate.json", check)
        slots, kind_of, estimates = {}, {}, {}
        for i, o in enumerate(loc["objects"]):
            oid = o["id"] if o["id"] in ids else (ids[i] if i < len(ids) else o["id"])
            kind_of[oid] = o["kind"]
            slots.setdefault(o["kind"], o["slot"])
            for k, v in o.get("estimates", {}).items():  # an authored value stays inside the VLM range file
                estimates[k] = float(np.clip(v, R.VLM_RANGES[k].low, R.VLM_RANGES[k].high))
        if "drawer" in slots:
            slots["drawer"] = "center"  # the drawer occupies the center slot (paper appendix), as offline
        doc["vptwin"] = {"slots": slots, "kinds": kind_of, "estimates": estimates}
        return doc


class OpenAIBackend:
    """`PlannerBackend` over an OpenAI-compatible server (see module doc)."""

    def __init__(self, config: ChatConfig, kin: dict[str, ikm.ArmKinematics]):
        self.backend_id = f"openai/{config.model}"
        self.client = scene_client(config)
        self.kin = kin
        self.scene_parser = VLMSceneParser(self.client)
        self._task = ""

    def take_calls(self) -> list:
        """The VLMCall records since the last take (one per attempt), for the trial log."""
        return self.client.take_calls()

    # -- propose / refine -------------------------------------------------------------------------------------
    def _stage_text(self, note: MotionNote, index: int) -> dict[str, str]:
        stages = stages_of(note, index)
        lines, primitives = [], []
        for _, stage in stages:
            primitives += [p for p in stage.primitives if p not in primitives]
            for rule in stage.waypoints:
                prefix = f"[{stage.name}] " if index == WHOLE_SKILL else ""
                lines.append(f"  {len(lines) + 1}. {prefix}role={rule.role} where={rule.where} "
                             f"primitive={rule.primitive}")
        whole = index == WHOLE_SKILL
        if whole:  # the baseline: no note, no substages, the primitive schema and the whole-skill text only
            primitives = list(PRIMITIVES)
        return {"index": str(index), "substage": "whole_skill" if whole else stages[0][1].name,
                "primitives": ", ".join(primitives), "waypoints": "\n".join(lines) or "  (none given)",
                "success": self._task if whole else stages[0][1].success}

    def _propose_text(self, request: ProposeRequest) -> str:
        ctx = request.ctx
        self._task = request.task
        note = request.note
        return PROMPTS["propose"].format(
            note=note.text if note else "(none)", reminder=note.reminder if note else "(none)",
            **self._stage_text(note, request.index),
            slot=ctx.slot, slot_xy=_vec(ctx.object_xy), arm=ctx.arm, tcp=_vec(ctx.tcp[ctx.arm]),
            object_now=_vec(ctx.object_now), images="the current image")

    def _plan_check(self, request: ProposeRequest):
        allowed = set(self._stage_text(request.note, request.index)["primitives"].split(", "))
        arm = request.ctx.arm

        def check(doc: dict) -> list[str]:
            out = []
            if doc["substage"] != request.index:
                out.append(f"$.substage: {doc['substage']}, this request plans substage {request.index}")
            if not doc["steps"]:
                out.append("$.steps: empty, write at least one step")
            for i, s in enumerate(doc["steps"]):
                where = f"$.steps[{i}]"
                if s["primitive"] not in allowed:
                    out.append(f"{where}.primitive: {s['primitive']} is not allowed here "
                               f"({', '.join(sorted(allowed))})")
                if s["arm"] != arm:
                    out.append(f"{where}.arm: {s['arm']!r}, the {arm} arm does this skill")
                if s["primitive"] == "MOVE" and "tcp_m" not in s:
                    out.append(f"{where}: a MOVE needs tcp_m (the fingertip target in metres)")
                if "tcp_m" in s:
                    x, y, z = s["tcp_m"]
                    if z < rig.TABLE_TOP_Z - 0.005:
                        out.append(f"{where}.tcp_m: z = {z:.3f} m is below the table top ({rig.TABLE_TOP_Z} m)")
                    if abs(x) > WORKSPACE_M or abs(y) > WORKSPACE_M:
                        out.append(f"{where}.tcp_m: ({x:.3f}, {y:.3f}) is off the table")
            return out

        return check

    def _plan(self, request: ProposeRequest, doc: dict, round_: int) -> SymbolicPlan:
        waypoints = waypoints_from_steps(doc["steps"], request.ctx, request.note, self.kin)
        name = "whole_skill" if request.index == WHOLE_SKILL else request.note.substages[request.index].name
        params = {k: float(v) for k, v in doc.get("params", {}).items()}
        return SymbolicPlan(request.index, name, round_, params, waypoints, doc["rationale"])

    def propose(self, request: ProposeRequest) -> SymbolicPlan:
        doc = self.client.ask("propose", [self._propose_text(request), request.image], SCHEMAS["plan"], "plan.json",
                              self._plan_check(request), request.index, 0)
        return self._plan(request, doc, 0)

    def refine(self, request: RefineRequest) -> SymbolicPlan:
        prop, round_ = request.propose, len(request.history)
        stage = self._stage_text(prop.note, prop.index)
        history = "; ".join(f"round {r}: {v.code or 'failed'}: {v.feedback}"
                            for r, (_, v) in enumerate(request.history))
        images, labels = [prop.image], ["the current image"]
        if request.judged is not None:
            extra, more = _judge_images(request.judged)
            images, labels = images + extra, labels + more
        text = PROMPTS["refine"].format(index=stage["index"], substage=stage["substage"],
                                        feedback=request.verdict.feedback,
                                        plan=json.dumps(plan_document(request.failed), indent=1),
                                        history=history or "none", images=", ".join(labels))
        doc = self.client.ask("refine", [self._propose_text(prop), text, *images], SCHEMAS["plan"], "plan.json",
                              self._plan_check(prop), prop.index, round_)
        return self._plan(prop, doc, round_)

    # -- judge --------------------------------------------------------------------------------------------------
    def judge(self, request: JudgeRequest) -> Verdict:
        self._task = request.task
        stage = self._stage_text(request.note, request.index)
        images, labels = _judge_images(request)
        codes = list(FAILURE_CODES)
        text = PROMPTS["judge"].format(index=stage["index"], substage=stage["substage"], success=stage["success"],
                                       images=", ".join(["the current image", *labels]),
                                       sim_state=sim_state_text(request), codes=", ".join(codes) or "any")
        doc = self.client.ask("judge", [text, request.image, *images], SCHEMAS["verdict"], "verdict.json",
                              substage=request.index, round_=request.round)
        b_vp = None if request.stills is None else bool(doc["b_vp"])
        passed = doc["b_sim"] and b_vp is not False
        score = float(doc.get("closeness", 1.0 if passed else 0.0))
        return Verdict(bool(doc["b_sim"]), b_vp, "" if passed else (doc["failure_code"] or "failed"),
                       doc["feedback"], score)

    # -- the cached motion-note passes ---------------------------------------------------------------------------
    def write_motion_note(self, family: str, strips: list[list[np.ndarray]]) -> dict:
        """First pass: the motion note (motion_note.json) from teleop strips (episodes x 21 stills)."""
        content: list = [PROMPTS["motion_note"].format(family=family), *_strip_content(strips)]

        def check(doc: dict) -> list[str]:
            return [] if doc["family"] == family else [f"$.family: {doc['family']!r}, this task is {family!r}"]

        return self.client.ask("motion_note", content, SCHEMAS["motion_note"], "motion_note.json", check)

    def write_substages(self, family: str, note: dict, strips: list[list[np.ndarray]], count: int = 6) -> dict:
        """Second pass: `count` substages (substages.json) from the motion note and the same strips."""
        rules = "\n".join(f"  {r['order']}. {r['rule']}" for r in note["waypoint_rules"])
        text = PROMPTS["substages"].format(family=family, count=count, reminder=note["reminder"],
                                           note=f"{note['motion']}\nJaw: {note['jaw_timing']}\nContact: "
                                                f"{note['contact']}\nWithdrawal: {note['withdrawal']}\n"
                                                f"Waypoint rules:\n{rules}")

        def check(doc: dict) -> list[str]:
            out = [] if doc["family"] == family else [f"$.family: {doc['family']!r}, this task is {family!r}"]
            if len(doc["substages"]) != count:
                out.append(f"$.substages: {len(doc['substages'])} substages, expected {count}")
            for i, s in enumerate(doc["substages"]):
                out += [f"$.substages[{i}].waypoints[{j}].primitive: {w['primitive']} is not in the substage's "
                        f"primitives" for j, w in enumerate(s["waypoints"]) if w["primitive"] not in s["primitives"]]
            return out

        return self.client.ask("substages", [text, *_strip_content(strips)], SCHEMAS["substages"], "substages.json",
                               check)


# ---------------------------------------------------------------------------------------------------------------
# plain-data helpers (tested without a server)
# ---------------------------------------------------------------------------------------------------------------
def waypoints_from_steps(steps: list[dict], ctx: SceneContext, note: MotionNote,
                         kin: dict[str, ikm.ArmKinematics]) -> list[Waypoint]:
    """plan.json steps -> executable waypoints. A step without tcp_m holds the previous target (or the joints,
    after HOME); the wrist keeps the committed rotation unless a step gives pitch_deg; with neither, the note's
    first reachable pitch at the first target (PITCH_SWEEP_DEG, steepest first)."""
    arm = ctx.arm
    head = heading_frame(arm, ctx.object_start)[:2, 0]
    q6 = ctx.q[7 * rig.ARMS.index(arm):7 * rig.ARMS.index(arm) + 6]
    cur: np.ndarray | None = ctx.tcp[arm].copy()
    rot = ctx.rot
    out: list[Waypoint] = []
    for s in steps:
        prim, jaw, dur = s["primitive"], float(s["jaw_m"]), float(s["duration_s"])
        if prim == "HOME":
            out.append(Waypoint(s["role"], prim, arm, jaw, dur))
            cur = None
            continue
        if "tcp_m" in s:
            cur = np.asarray(s["tcp_m"], float)
        if cur is None:  # a HOLD / GRIP / RELEASE after HOME keeps the joints
            out.append(Waypoint(s["role"], prim, arm, jaw, dur))
            continue
        if "pitch_deg" in s:
            rot = ikm.pitched_rotation(head, float(s["pitch_deg"]))
        elif rot is None:  # the first reachable pitch, steepest first
            found = ikm.reachable_pitch(kin[arm], cur, head, q6, PITCH_SWEEP_DEG)
            rot = ikm.pitched_rotation(head, found[0] if found else PITCH_SWEEP_DEG[0])
        out.append(Waypoint(s["role"], prim, arm, jaw, dur, cur.copy(), rot))
    return out


def plan_document(plan: SymbolicPlan) -> dict:
    """A SymbolicPlan as plan.json (what refine shows the model)."""
    steps = []
    for w in plan.waypoints:
        step = {"primitive": w.primitive, "role": w.role, "arm": w.arm, "jaw_m": round(w.jaw, 4),
                "duration_s": round(w.duration_s, 3)}
        if w.pos is not None:
            step["tcp_m"] = [round(float(v), 4) for v in w.pos]
        steps.append(step)
    return {"substage": plan.substage, "rationale": plan.rationale, "params": plan.params, "steps": steps}


def _judge_images(request: JudgeRequest) -> tuple[list[np.ndarray], list[str]]:
    images, labels = [], []
    if request.stills is not None:
        images += list(request.stills)
        labels.append(f"{len(request.stills)} predicted real-domain stills at 0, 20, 40, 60, 80, 100 %")
    clips = np.asarray(request.rollout.clips)
    if clips.ndim == 5 and clips.shape[1]:
        seed0 = clips[0]
        at = request.whole_at if request.index == WHOLE_SKILL else SIM_WINDOW
        images += [seed0[int(round(f * (len(seed0) - 1)))] for f in at]
        labels.append(f"the seed-0 simulation at {', '.join(f'{f * 100:.0f}' for f in at)} %")
    if request.stills is None:
        labels.append("no predicted video: judge the simulation alone and set b_vp to true")
    return images, labels


def sim_state_text(request: JudgeRequest) -> str:
    roll, arm = request.rollout, request.ctx.arm
    n = len(roll.pos)
    lines = []
    for f in STATE_AT:
        i = int(round(f * (n - 1)))
        objects = ", ".join(f"{name} {_vec(roll.pos[i, k])}" for k, name in enumerate(roll.names))
        line = f"  {f * 100:3.0f} %: {arm} fingertip {_vec(roll.tcp[arm][i])}; {objects or 'no objects'}"
        if roll.opening is not None:
            line += f"; drawer opening {float(roll.opening[i]):.3f} m"
        lines.append(line)
    return "\n".join(lines)


def _strip_content(strips: list[list[np.ndarray]]) -> list:
    content: list = []
    for e, strip in enumerate(strips, start=1):
        for i, frame in enumerate(strip):
            pct = 100 * i / max(len(strip) - 1, 1)
            content += [f"Episode {e}, {pct:.0f} %:", frame]
    return content


class VLMOutcomeJudge:
    """Did an episode succeed, from its stills alone (`vptwin label LOG --vlm`, a real rig's outcome): the
    paper's success prompt (twin/prompts/success.txt) turns the episode's stills into its success criterion,
    then ours (prompts/outcome.txt) asks whether the stills meet it. `judge` returns (success, failure mode,
    reason); every exchange is a VLMCall (`take_calls`)."""

    def __init__(self, config: ChatConfig):
        self.client = scene_client(config)
        self.backend_id = self.client.backend_id

    def take_calls(self) -> list:
        return self.client.take_calls()

    def judge(self, stills: dict[float, np.ndarray], family: str, variant: str) -> tuple[bool, str, str]:
        fractions = sorted(stills)
        images: list = []
        for f in fractions:
            images += [f"Image 01 at {f * 100:.0f} %:" if f else "Image 01 (0 %):", stills[f]]
        doc = self.client.ask("success", [P.PROMPTS["success"], *images], P.SCHEMAS["success"], "success.json")
        kinds = [k for k in doc["kinds"] if 1 in k["images"]] or doc["kinds"]
        if not kinds:
            raise VPTwinError(f"VLM success call to {self.client.config.model}: no kind holds Image 01")
        task = f"{family} ({variant}): {get_family(family).description}"
        prompt = PROMPTS["outcome"].format(task=task, criterion=kinds[0]["success"],
                                           fractions=", ".join(f"{f * 100:.0f} %" for f in fractions))
        verdict = self.client.ask("outcome", [prompt, *[stills[f] for f in fractions]], SCHEMAS["outcome"],
                                  "outcome.json")
        return bool(verdict["success"]), str(verdict.get("failure_mode", "")).strip(), str(verdict["reason"])
