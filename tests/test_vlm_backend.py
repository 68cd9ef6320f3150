"""The OpenAI-compatible VLM backend against a loopback chat-completions server that replies from a script.

Each test starts `http.server` on 127.0.0.1 (port 0) in a thread; the server records every request (headers and
JSON body) and answers with the next scripted reply (status, content, delay).
"""

from __future__ import annotations

import base64
import hashlib
import json
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from types import SimpleNamespace

import numpy as np
import pytest

from vptwin_rt.config.common import BackendOptions
from vptwin_rt.errors import VPTwinError
from vptwin_rt.planner.chat import API_KEY_ENV, ChatClient, ChatConfig, extract_json

PLAN_SCHEMA = {"type": "object", "required": ["substage", "steps", "rationale"],
               "properties": {"substage": {"type": "integer"}, "rationale": {"type": "string"},
                              "steps": {"type": "array", "items": {"type": "object"}}}}
GOOD = {"substage": 0, "rationale": "straight in", "steps": []}


def fenced(doc: dict) -> str:
    return f"Reasoning first.\n```json plan.json\n{json.dumps(doc)}\n```\n"


class Script:
    """The loopback server: `replies` is a list of (status, content or raw body, delay_s)."""

    def __init__(self, replies: list[tuple[int, str, float]]):
        self.replies = list(replies)
        self.requests: list[dict] = []
        script = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self):  # noqa: N802 - the http.server API
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                script.requests.append({"path": self.path, "headers": dict(self.headers), "body": body})
                status, content, delay = script.replies.pop(0) if script.replies else (500, "script ended", 0)
                if delay:
                    threading.Event().wait(delay)
                if status == 200:
                    data = json.dumps({"id": "x", "object": "chat.completion", "model": body["model"], "choices": [
                        {"index": 0, "message": {"role": "assistant", "content": content},
                         "finish_reason": "stop"}]}).encode()
                else:
                    data = json.dumps({"error": {"message": content}}).encode()
                try:
                    self.send_response(status)
                    self.send_header("Content-Type", "application/json")
                    self.send_header("Content-Length", str(len(data)))
                    self.end_headers()
                    self.wfile.write(data)
                except (BrokenPipeError, ConnectionResetError):  # the client gave up (timeout)
                    pass

            def log_message(self, *args):  # quiet
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.server.daemon_threads = True
        self.server.block_on_close = False
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/v1"

    def close(self):
        self.server.shutdown()
        self.server.server_close()


@pytest.fixture
def serve():
    servers = []

    def start(*replies):
        servers.append(Script([r if isinstance(r, tuple) else (200, r, 0) for r in replies]))
        return servers[-1]

    yield start
    for s in servers:
        s.close()


def client(script: Script, **kw) -> ChatClient:
    config = ChatConfig(script.url, "test-vlm", timeout_s=kw.pop("timeout_s", 5.0), backoff_s=0, **kw)
    return ChatClient(config, "openai/test-vlm", "SYSTEM PROMPT", "Fix this: {error} ({schema_name})")


def user_text(request: dict) -> str:
    parts = [p for msg in request["body"]["messages"] if msg["role"] == "user"
             for p in (msg["content"] if isinstance(msg["content"], list) else [{"type": "text",
                                                                                  "text": msg["content"]}])]
    return "\n".join(p["text"] for p in parts if p["type"] == "text")


def test_a_valid_reply_parses(serve):
    s = serve(fenced(GOOD))
    c = client(s)
    assert c.ask("propose", ["plan it"], PLAN_SCHEMA, "plan.json") == GOOD
    (req,) = s.requests
    assert req["path"] == "/v1/chat/completions" and req["body"]["model"] == "test-vlm"
    assert req["body"]["messages"][0] == {"role": "system", "content": "SYSTEM PROMPT"}
    (call,) = c.take_calls()
    assert (call.call, call.attempt, call.error, call.http_status) == ("propose", 1, "", 200)
    assert c.take_calls() == []  # drained


def test_json_is_found_fenced_or_bare():
    assert extract_json(fenced(GOOD)) == GOOD
    assert extract_json(json.dumps(GOOD)) == GOOD
    assert extract_json("The plan is " + json.dumps(GOOD) + " as asked.") == GOOD
    assert extract_json("```\n{\"a\": 1}\n```\nthen ```json\n{\"a\": 2}\n```") == {"a": 2}  # the last block
    for bad in ("no json here", "```json\n{broken\n```"):
        with pytest.raises(ValueError):
            extract_json(bad)


def test_a_schema_violation_is_retried_with_the_error_quoted(serve):
    s = serve(fenced({"substage": 0, "steps": []}), fenced(GOOD))
    c = client(s)
    assert c.ask("propose", ["plan it"], PLAN_SCHEMA, "plan.json") == GOOD
    assert len(s.requests) == 2
    retry = s.requests[1]["body"]["messages"]
    assert retry[-2]["role"] == "assistant" and "substage" in retry[-2]["content"]  # its own reply, then the error
    assert "missing required key 'rationale'" in retry[-1]["content"] and "plan.json" in retry[-1]["content"]
    first, second = c.take_calls()
    assert "missing required key 'rationale'" in first.error and second.error == ""
    assert (first.attempt, second.attempt) == (1, 2)


def test_persistent_violations_end_in_one_clear_error(serve):
    s = serve(*[fenced({"substage": "zero"})] * 5)
    c = client(s, retries=2)
    with pytest.raises(VPTwinError) as err:
        c.ask("judge", ["judge it"], PLAN_SCHEMA, "plan.json")
    text = str(err.value)
    assert len(s.requests) == 3  # the first try and two retries, no more
    assert "\n" not in text and "judge" in text and "after 3 attempts" in text
    assert "$.substage: expected integer" in text
    assert [call.attempt for call in c.take_calls()] == [1, 2, 3]


def test_a_custom_check_is_fed_back_like_a_schema_error(serve):
    s = serve(fenced({**GOOD, "substage": 2}), fenced(GOOD))
    c = client(s)
    check = lambda doc: [] if doc["substage"] == 0 else ["$.substage: plan substage 0"]  # noqa: E731
    assert c.ask("propose", ["plan it"], PLAN_SCHEMA, "plan.json", check) == GOOD
    assert "plan substage 0" in user_text(s.requests[1])


def test_a_server_slower_than_the_timeout_gives_a_timeout_error(serve):
    s = serve((200, fenced(GOOD), 2.0))
    c = client(s, timeout_s=0.3, retries=0)
    with pytest.raises(VPTwinError, match=r"after 1 attempt: no reply within 0.3 s \(timeout\)"):
        c.ask("propose", ["plan it"], PLAN_SCHEMA, "plan.json")
    (call,) = c.take_calls()
    assert "timeout" in call.error and call.http_status == 0


def test_http_500_is_retried(serve):
    s = serve((500, "overloaded", 0), fenced(GOOD))
    c = client(s)
    assert c.ask("propose", ["plan it"], PLAN_SCHEMA, "plan.json") == GOOD
    assert len(s.requests) == 2 and s.requests[0]["body"] == s.requests[1]["body"]  # the same request again
    first, second = c.take_calls()
    assert first.http_status == 500 and "HTTP 500" in first.error and "overloaded" in first.error
    assert second.http_status == 200 and second.error == ""


def test_an_auth_error_is_not_retried_and_names_the_key_variable(serve):
    s = serve((401, "bad key", 0), fenced(GOOD))
    with pytest.raises(VPTwinError, match=f"HTTP 401.*{API_KEY_ENV}"):
        client(s).ask("propose", ["plan it"], PLAN_SCHEMA, "plan.json")
    assert len(s.requests) == 1


def test_the_image_is_sent_as_a_data_url_and_logged_by_hash(serve):
    import cv2

    s = serve(fenced(GOOD))
    c = client(s)
    rgb = np.zeros((12, 16, 3), np.uint8)
    rgb[2:6, 3:9] = (255, 0, 0)  # a red patch: RGB order must survive the BGR encoder
    c.ask("propose", ["before", rgb, "after"], PLAN_SCHEMA, "plan.json")
    parts = s.requests[0]["body"]["messages"][1]["content"]
    assert [p["type"] for p in parts] == ["text", "image_url", "text", "text"]  # the schema text last
    url = parts[1]["image_url"]["url"]
    assert url.startswith("data:image/png;base64,")
    png = base64.b64decode(url.split(",", 1)[1])
    decoded = cv2.cvtColor(cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    assert np.array_equal(decoded, rgb)
    (call,) = c.take_calls()
    sha = hashlib.sha256(png).hexdigest()
    assert list(call.images) == [f"sha256:{sha} 16x12 png {len(png)} B"]
    assert f"sha256:{sha}" in call.request and "base64" not in call.request


def test_every_exchange_goes_to_the_trial_log_and_the_key_never_does(serve, tmp_path, monkeypatch):
    from recorder import EpisodeWriter
    from replay import open_log
    from schemas import topics
    from schemas.records import EpisodeMeta
    from vptwin_rt.planner.trial import vlm_records

    secret = "sk-test-0123456789-secret"
    monkeypatch.setenv(API_KEY_ENV, secret)
    s = serve(fenced({"substage": 0}), (503, "busy", 0), fenced(GOOD))
    backend = SimpleNamespace(backend_id="openai/test-vlm", client=client(s))
    backend.take_calls = backend.client.take_calls
    image = np.full((8, 8, 3), 200, np.uint8)
    backend.client.ask("propose", ["plan it", image], PLAN_SCHEMA, "plan.json", substage=1, round_=2)
    assert all(r["headers"]["Authorization"] == f"Bearer {secret}" for r in s.requests)
    path = tmp_path / "trial.mcap"
    with EpisodeWriter(path, EpisodeMeta(episode_id="t1", family="grasp_cup")) as w:
        w.add_step(5, frame=image, action=np.zeros(14))
        for topic, msg in vlm_records(backend, "t1", 5):
            w.add_message(topic, 5, msg)
    with open_log(path) as log:
        calls = [msg for _, msg in log.records(topics.VLM_CALL)]
    assert len(calls) == len(s.requests) == 3
    assert [(c.attempt, c.http_status) for c in calls] == [(1, 200), (2, 503), (3, 200)]
    assert all((c.trial_id, c.call, c.substage, c.round, c.model) == ("t1", "propose", 1, 2, "test-vlm")
               for c in calls)
    assert calls[0].reply == fenced({"substage": 0}) and "missing required key" in calls[0].error
    assert calls[2].reply == fenced(GOOD) and calls[2].error == "" and calls[2].latency_s > 0
    assert json.loads(calls[2].request)["messages"][0]["content"] == "SYSTEM PROMPT"
    assert secret.encode() not in path.read_bytes()
    assert all(secret not in c.request + c.url for c in calls)


def _propose_request():
    from tests.planner_notes import tiny_note
    from vptwin_rt.planner.backend import ProposeRequest
    from vptwin_rt.planner.skills import SceneContext

    cup = np.array([0.0, 0.0, 0.744])
    ctx = SceneContext("grasp_cup", "", "center", np.zeros(2), np.zeros(14),
                       {"left": np.array([-0.3, -0.2, 0.9]), "right": np.array([0.3, -0.2, 0.9])}, cup, cup.copy(),
                       arm="right")
    return ProposeRequest(tiny_note(), 0, ctx, np.zeros((16, 16, 3), np.uint8), 7)


def test_propose_turns_a_plan_into_waypoints_and_checks_it_against_the_substage(serve):
    from vptwin_rt.planner.vlm import OpenAIBackend

    step = {"primitive": "MOVE", "role": "pre_grasp", "arm": "right", "tcp_m": [0.1, -0.1, 0.81],
            "pitch_deg": 40, "jaw_m": 0.08, "duration_s": 1.3}
    wrong = {"substage": 0, "rationale": "r", "steps": [{**step, "primitive": "GRIP"}, {**step, "arm": "left"}]}
    good = {"substage": 0, "rationale": "standoff then in", "steps": [step, {**step, "role": "approach",
                                                                            "tcp_m": [0.0, 0.0, 0.79]}]}
    s = serve(fenced(wrong), fenced(good))
    backend = OpenAIBackend(ChatConfig(s.url, "test-vlm", backoff_s=0), kin={})
    plan = backend.propose(_propose_request())
    feedback = user_text(s.requests[1])
    assert "GRIP is not allowed here" in feedback and "the right arm does this skill" in feedback
    assert "Substage 0 \"reach\"" in user_text(s.requests[0]) and "slot center" in user_text(s.requests[0])
    assert (plan.substage, plan.name, plan.round, plan.rationale) == (0, "reach", 0, "standoff then in")
    assert [w.role for w in plan.waypoints] == ["pre_grasp", "approach"]
    assert np.allclose(plan.waypoints[1].pos, [0.0, 0.0, 0.79]) and plan.waypoints[1].rot.shape == (3, 3)
    assert [c.call for c in backend.take_calls()] == ["propose", "propose"]


def test_the_vlm_scene_parser_gives_reconstruct_its_slot(serve):
    from vptwin_rt.planner.loop import reconstruct_slot
    from vptwin_rt.planner.vlm import VLMSceneParser, scene_client

    parse = {"objects": [{"id": "obj_1", "appearance": "green cup", "parts": [], "softbody": "none",
                          "relations": [], "notes": ""}],
             "per_image": [{"image": 1, "visible": ["obj_1"], "present": ["obj_1"]}]}
    locate = {"objects": [{"id": "obj_1", "kind": "cup", "slot": "left", "estimates": {"cup.height_cm": 99.0}}]}
    s = serve(fenced(parse), fenced(locate))
    parser = VLMSceneParser(scene_client(ChatConfig(s.url, "test-vlm", backoff_s=0)))
    assert reconstruct_slot("grasp_cup", np.zeros((16, 16, 3), np.uint8), parser) == "left"
    assert user_text(s.requests[0]).startswith("Look at these photographs.")  # the paper's prompt, verbatim
    assert "left: [" in user_text(s.requests[1])  # the locate call lists the grid's slots
    assert [c.call for c in parser.take_calls()] == ["scene_parse", "locate"]


def test_backend_flags_give_one_clear_line():
    # the options check themselves when made (`__post_init__` calls `chat()`), so each is made inside the raises
    chat = lambda **kw: BackendOptions(**{"backend": "openai", "vlm_timeout": 5.0, "vlm_retries": 2,  # noqa: E731
                                          **kw}).chat()
    assert chat(backend="offline") is None
    with pytest.raises(VPTwinError, match="needs --base-url"):
        chat()
    with pytest.raises(VPTwinError, match="--model is required"):
        chat(base_url="http://127.0.0.1:1/v1")
    with pytest.raises(VPTwinError, match="http"):
        chat(base_url="127.0.0.1:8000", model="m")
    with pytest.raises(VPTwinError, match="need --backend openai"):
        chat(backend="offline", model="m")
    config = chat(base_url="http://user:pw@127.0.0.1:8000/v1/", model="m")
    assert config.endpoint == "http://user:pw@127.0.0.1:8000/v1/chat/completions"
    assert config.safe_endpoint == "http://127.0.0.1:8000/v1/chat/completions"


def test_every_prompt_schema_stays_inside_the_validated_subset():
    from vptwin_rt import schema_check
    from vptwin_rt.planner.backend import PROMPTS, SCHEMAS
    from vptwin_rt.twin import perception

    for schema in [*SCHEMAS.values(), *perception.SCHEMAS.values()]:
        schema_check.check_schema(schema)
    with pytest.raises(ValueError, match="oneOf"):
        schema_check.check_schema({"type": "object", "oneOf": []})
    assert {"propose", "judge", "refine", "locate", "motion_note", "substages", "system", "retry"} <= set(PROMPTS)
    assert schema_check.problems({"jaw_m": 0.1}, SCHEMAS["plan"]["properties"]["steps"]["items"]) == [
        "$: missing required key 'primitive'", "$: missing required key 'role'", "$: missing required key 'arm'",
        "$: missing required key 'duration_s'", "$.jaw_m: 0.1 is above the maximum 0.08"]
