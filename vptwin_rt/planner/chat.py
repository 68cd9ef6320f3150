"""An OpenAI-compatible chat-completions client for VLM calls: images in, one validated JSON document out.

`ChatClient.ask(call, content, schema)` POSTs `{base_url}/chat/completions` (what vLLM, Ollama and hosted APIs
serve) with a system message and one user message whose content parts are text and `image_url` parts (a
`data:` URL of a PNG or JPEG encoded with OpenCV). From the reply it takes the fenced (or bare) JSON, validates
it against the schema (`vptwin_rt.schema_check`) and any extra check the caller gives, and returns it.

Bounded retries, one budget for every kind of failure (`retries`, default 2: three attempts in all):
* a reply that does not parse or validate is answered with the retry prompt, which quotes the error;
* a timeout (`timeout_s` per request), a refused connection, HTTP 429 or 5xx resends the same request after
  `backoff_s`;
* any other HTTP error (400, 401, 404 ...) stops at once.
Then one `VPTwinError` line says which call, model and server failed and why, never a traceback.

Every attempt is kept as a `vptwin.v1.VLMCall` record (`calls`, drained with `take_calls()`): call name,
substage, round, attempt, model, URL, the request body with each image replaced by its sha256, the image refs
(sha256, size, format, bytes), the reply text, latency, HTTP status and error. The API key comes from an
environment variable (`VPTWIN_VLM_API_KEY` by default; optional for local servers), goes only into the
Authorization header and is never recorded.

This module needs only the standard library (OpenCV is imported when an image is encoded), so the CLI can add
its flags without loading anything heavy.
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
import re
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from schemas import messages as m
from vptwin_rt import schema_check
from vptwin_rt.errors import VPTwinError

API_KEY_ENV = "VPTWIN_VLM_API_KEY"
BACKENDS = ("offline", "openai")
IMAGE_FORMATS = ("png", "jpeg")
MAX_PROBLEMS = 8  # validation problems quoted back to the model (and into the error line)


@dataclass(frozen=True)
class ChatConfig:
    base_url: str  # e.g. http://127.0.0.1:8000/v1 (vLLM), http://127.0.0.1:11434/v1 (Ollama)
    model: str
    api_key_env: str = API_KEY_ENV
    timeout_s: float = 120.0  # per request
    retries: int = 2  # extra attempts after the first, shared by bad replies and transport failures
    backoff_s: float = 1.0  # wait before resending after a transport failure (times the attempt number)
    temperature: float = 0.0
    max_tokens: int = 2048
    image_format: str = "png"

    def check(self) -> ChatConfig:
        url = urllib.parse.urlsplit(self.base_url)
        if url.scheme not in ("http", "https") or not url.netloc:
            raise VPTwinError(f"--base-url must be an http(s) URL such as http://127.0.0.1:8000/v1, got "
                              f"{self.base_url!r}")
        if not self.model:
            raise VPTwinError("--model is required with --backend openai (the model name the server serves)")
        if not self.timeout_s > 0:
            raise VPTwinError(f"--vlm-timeout must be positive, got {self.timeout_s}")
        if self.retries < 0:
            raise VPTwinError(f"--vlm-retries must be 0 or more, got {self.retries}")
        if self.image_format not in IMAGE_FORMATS:
            raise VPTwinError(f"image format must be one of {', '.join(IMAGE_FORMATS)}, got {self.image_format!r}")
        return self

    @property
    def endpoint(self) -> str:
        return self.base_url.rstrip("/") + "/chat/completions"

    @property
    def safe_endpoint(self) -> str:
        """The endpoint without any user:password@ part (what logs and errors show)."""
        url = urllib.parse.urlsplit(self.endpoint)
        return urllib.parse.urlunsplit(url._replace(netloc=url.hostname + (f":{url.port}" if url.port else "")))


# ---------------------------------------------------------------------------------------------------------------
# replies: the JSON inside
# ---------------------------------------------------------------------------------------------------------------
_FENCE = re.compile(r"```[^\n`]*\n(.*?)```", re.S)


class ReplyError(ValueError):
    """A reply the model should be asked to correct (str: what is wrong, quoted back to it)."""


def extract_json(text: str):
    """The JSON document in a reply: the last fenced block that parses, else the bare text, else the outermost
    {...}. ReplyError when there is none."""
    blocks = _FENCE.findall(text)
    error = ""
    for block in reversed(blocks):
        try:
            return json.loads(block)
        except json.JSONDecodeError as exc:
            error = error or f"the fenced block is not valid JSON ({exc})"
    if blocks:
        raise ReplyError(error)
    stripped = text.strip()
    try:
        return json.loads(stripped)
    except json.JSONDecodeError:
        pass
    start, end = stripped.find("{"), stripped.rfind("}")
    if 0 <= start < end:
        try:
            return json.loads(stripped[start:end + 1])
        except json.JSONDecodeError as exc:
            raise ReplyError(f"the JSON object in the reply does not parse ({exc})") from None
    raise ReplyError("the reply holds no JSON object (expected one fenced ```json block)")


def reply_text(body: dict) -> str:
    """choices[0].message.content of a chat-completions reply (a string, or a list of text parts)."""
    try:
        content = body["choices"][0]["message"]["content"]
    except (KeyError, IndexError, TypeError):
        raise ReplyError("the server's reply has no choices[0].message.content") from None
    if isinstance(content, list):
        content = "".join(p.get("text", "") for p in content if isinstance(p, dict))
    if not isinstance(content, str):
        raise ReplyError("choices[0].message.content is not text")
    return content


# ---------------------------------------------------------------------------------------------------------------
# images
# ---------------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class EncodedImage:
    data_url: str
    ref: str  # "sha256:<hex> <W>x<H> <format> <bytes> B": what the log keeps instead of the bytes

    @property
    def sha_ref(self) -> str:
        return self.ref.split(" ", 1)[0]


def encode_image(rgb, image_format: str = "png") -> EncodedImage:
    """An HxWx3 uint8 RGB array as a data: URL (OpenCV PNG or JPEG) and its log reference."""
    import cv2
    import numpy as np

    arr = np.asarray(rgb)
    if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[2] != 3:
        raise VPTwinError(f"a VLM image must be HxWx3 uint8 RGB, got {arr.dtype} {arr.shape}")
    ok, buf = cv2.imencode(f".{'jpg' if image_format == 'jpeg' else 'png'}", cv2.cvtColor(arr, cv2.COLOR_RGB2BGR))
    if not ok:
        raise VPTwinError(f"OpenCV could not encode a {arr.shape} image as {image_format}")
    data = buf.tobytes()
    ref = f"sha256:{hashlib.sha256(data).hexdigest()} {arr.shape[1]}x{arr.shape[0]} {image_format} {len(data)} B"
    return EncodedImage(f"data:image/{image_format};base64,{base64.b64encode(data).decode()}", ref)


# ---------------------------------------------------------------------------------------------------------------
# the client
# ---------------------------------------------------------------------------------------------------------------
class _Transport(Exception):
    def __init__(self, message: str, status: int = 0, retry: bool = True, body: str = ""):
        super().__init__(message)
        self.status, self.retry, self.body = status, retry, body


class ChatClient:
    """See the module doc. `system`: the system prompt; `retry`: the retry prompt template ({error},
    {schema_name}, {schema}). Both are prompt files the caller loads (planner/prompts/)."""

    def __init__(self, config: ChatConfig, backend_id: str, system: str, retry: str):
        self.config = config.check()
        self.backend_id = backend_id
        self.system = system
        self.retry_prompt = retry
        self.calls: list = []  # vptwin.v1.VLMCall, one per attempt, until take_calls()
        self._api_key = os.environ.get(config.api_key_env) or None  # read once; never stored anywhere else

    def take_calls(self) -> list:
        calls, self.calls = self.calls, []
        return calls

    def ask(self, call: str, content: Sequence, schema: dict, schema_name: str,
            check: Callable[[dict], list[str]] | None = None, substage: int = -1, round_: int = 0) -> dict:
        """One call: `content` is a list of text (str) and images (HxWx3 uint8 RGB arrays), in order. Returns the
        reply's JSON document once it validates against `schema` and `check` (extra problems, one line each)."""
        parts, images = [], []
        for item in content:
            if isinstance(item, str):
                parts.append({"type": "text", "text": item})
            else:
                img = encode_image(item, self.config.image_format)
                images.append(img)
                parts.append({"type": "image_url", "image_url": {"url": img.data_url}})
        schema_text = json.dumps(schema, indent=1)
        parts.append({"type": "text", "text": f"{schema_name}:\n```json\n{schema_text}\n```"})
        messages: list[dict] = [{"role": "system", "content": self.system}, {"role": "user", "content": parts}]
        attempts = 1 + self.config.retries
        error = ""
        for attempt in range(1, attempts + 1):
            body = {"model": self.config.model, "messages": messages, "temperature": self.config.temperature,
                    "max_tokens": self.config.max_tokens}
            record = self._record(call, substage, round_, attempt, body, images)
            t0 = time.monotonic()
            text = ""
            try:
                status, raw = self._post(body)
                record.http_status = status
                try:
                    text = reply_text(json.loads(raw))
                except (json.JSONDecodeError, UnicodeDecodeError):
                    raise _Transport("the server's reply is not JSON", status, body=raw[:2000]) from None
                except ReplyError as exc:
                    raise _Transport(str(exc), status, body=raw[:2000]) from None
                doc = extract_json(text)
                problems = schema_check.problems(doc, schema)
                if not problems and check is not None:
                    problems = check(doc)
                if problems:
                    more = f" (and {len(problems) - MAX_PROBLEMS} more)" if len(problems) > MAX_PROBLEMS else ""
                    raise ReplyError(f"{schema_name} violated: " + "; ".join(problems[:MAX_PROBLEMS]) + more)
                record.latency_s, record.reply = time.monotonic() - t0, text
                self.calls.append(record)
                return doc
            except ReplyError as exc:
                error = str(exc)
                record.latency_s, record.reply, record.error = time.monotonic() - t0, text, error
                self.calls.append(record)
                messages = [*messages, {"role": "assistant", "content": text},
                            {"role": "user", "content": self.retry_prompt.format(
                                error=error, schema_name=schema_name, schema=schema_text)}]
            except _Transport as exc:
                error = str(exc)
                record.latency_s, record.reply, record.error = time.monotonic() - t0, exc.body, error
                record.http_status = exc.status
                self.calls.append(record)
                if not exc.retry:
                    attempts = attempt
                    break
                if attempt < attempts and self.config.backoff_s > 0:
                    time.sleep(self.config.backoff_s * attempt)
        line = " ".join(error.split())
        raise VPTwinError(f"VLM {call} call to {self.config.model} at {self.config.safe_endpoint} failed after "
                          f"{attempts} attempt{'s' if attempts > 1 else ''}: {line}")

    # -- internals ------------------------------------------------------------------------------------------
    def _post(self, body: dict) -> tuple[int, str]:
        headers = {"Content-Type": "application/json", "Accept": "application/json"}
        if self._api_key:
            headers["Authorization"] = f"Bearer {self._api_key}"
        request = urllib.request.Request(self.config.endpoint, data=json.dumps(body).encode(), headers=headers,
                                         method="POST")
        timeout = self.config.timeout_s
        try:
            with urllib.request.urlopen(request, timeout=timeout) as reply:
                return reply.status, reply.read().decode("utf-8")
        except urllib.error.HTTPError as exc:
            detail = _http_detail(exc)
            hint = f" (check ${self.config.api_key_env})" if exc.code in (401, 403) else ""
            raise _Transport(f"HTTP {exc.code} {exc.reason}{hint}: {detail}", exc.code,
                             retry=exc.code == 429 or exc.code >= 500, body=detail) from None
        except TimeoutError:  # socket.timeout is TimeoutError
            raise _Transport(f"no reply within {timeout:g} s (timeout)") from None
        except urllib.error.URLError as exc:
            if isinstance(exc.reason, TimeoutError):
                raise _Transport(f"no reply within {timeout:g} s (timeout)") from None
            raise _Transport(f"cannot reach the server ({exc.reason})") from None
        except (ConnectionError, OSError) as exc:  # reset mid-reply, a closed socket
            raise _Transport(f"connection failed ({exc})") from None

    def _record(self, call: str, substage: int, round_: int, attempt: int, body: dict, images: list):
        refs = {img.data_url: img.sha_ref for img in images}
        logged = json.loads(json.dumps(body))
        for message in logged["messages"]:
            if isinstance(message["content"], list):
                for part in message["content"]:
                    if part.get("type") == "image_url":
                        part["image_url"]["url"] = refs.get(part["image_url"]["url"], "image")
        return m.VLMCall(call=call, substage=substage, round=round_, attempt=attempt, backend_id=self.backend_id,
                         model=self.config.model, url=self.config.safe_endpoint, request=json.dumps(logged),
                         images=[img.ref for img in images], wall_time_ns=time.time_ns())


def _http_detail(exc: urllib.error.HTTPError) -> str:
    try:
        raw = exc.read().decode("utf-8", "replace")
    except Exception:  # noqa: BLE001 - the body is only detail for the error line
        return ""
    try:
        err = json.loads(raw).get("error")
        if isinstance(err, dict):
            return str(err.get("message", ""))[:300]
        if err:
            return str(err)[:300]
    except (json.JSONDecodeError, AttributeError):
        pass
    return " ".join(raw.split())[:300]
