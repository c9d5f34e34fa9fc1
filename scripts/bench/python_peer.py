"""The service a user would write in an afternoon instead of MotionGlot Server: FastAPI +
HF transformers + PyTorch, one request at a time, on the same GPT weights.

    python3 scripts/bench/python_peer.py BUNDLE_DIR [PORT] [THREADS]

It answers `POST /v1/robot/motion` with the body `motionglot bench serve` sends, so the same
load generator drives both:

    motionglot bench serve --url http://127.0.0.1:PORT --protocol rest --concurrency 1,8

The prompt is MotionGlot's template, as the server builds it: the task prefix and the request
text in the bundle's tokenizer, `<eop>`, `<tor>`; decoding is greedy with HF's KV
cache, limited to the robot motion codes and the end token like the server's constrained
decoding. It does less than the server (no VQ-VAE decode, no validation), which flatters it.
Needs `pip install torch transformers safetensors tokenizers fastapi uvicorn`.
"""
import json
import os
import sys
import threading

os.environ["HF_HUB_OFFLINE"] = "1"
import torch  # noqa: E402
import uvicorn  # noqa: E402
from fastapi import FastAPI  # noqa: E402
from pydantic import BaseModel  # noqa: E402
from safetensors.torch import load_file  # noqa: E402
from tokenizers import Tokenizer  # noqa: E402
from transformers import GPT2Config, GPT2LMHeadModel, LogitsProcessor  # noqa: E402

bundle = sys.argv[1]
port = int(sys.argv[2]) if len(sys.argv) > 2 else 8600
torch.set_num_threads(int(sys.argv[3]) if len(sys.argv) > 3 else 2)

config = json.load(open(os.path.join(bundle, "config.json")))
g = config["gpt"]
model = GPT2LMHeadModel(
    GPT2Config(
        vocab_size=g["vocab_size"],
        n_positions=g["n_positions"],
        n_embd=g["n_embd"],
        n_layer=g["n_layer"],
        n_head=g["n_head"],
        activation_function=g["activation_function"],
    )
).eval()
state = load_file(os.path.join(bundle, "gpt2.safetensors"))
state = {k if k.startswith(("transformer.", "lm_head")) else "transformer." + k: v for k, v in state.items()}
model.load_state_dict(state, strict=False)
model.tie_weights()
tokenizer = Tokenizer.from_file(os.path.join(bundle, "tokenizer.json"))

vocabulary = config["vocabulary"]
control = vocabulary["control"]
end = control["eog_ttrm"]["id"]  # the end of a text-to-robot answer
robot = vocabulary["robot_motion"]
allowed = torch.tensor(list(range(robot["start"], robot["start"] + robot["count"])) + [end])
prefix = config["prefixes"]["robot"]
end_of_prompt, task_start = control["eop"]["id"], control["tor"]["id"]


class MotionOnly(LogitsProcessor):
    def __call__(self, input_ids, scores):
        masked = torch.full_like(scores, float("-inf"))
        masked[:, allowed] = scores[:, allowed]
        return masked


class Options(BaseModel):
    seed: int | None = None
    max_tokens: int = 48


class Request(BaseModel):
    text: str
    stream: bool = False
    options: Options = Options()


app = FastAPI()
one_at_a_time = threading.Lock()


@app.post("/v1/robot/motion")
def robot_motion(request: Request):
    prompt = tokenizer.encode(prefix + request.text).ids + [end_of_prompt, task_start]
    ids = torch.tensor([prompt])
    with one_at_a_time, torch.inference_mode():
        out = model.generate(
            ids,
            attention_mask=torch.ones_like(ids),
            max_new_tokens=request.options.max_tokens,
            do_sample=False,
            eos_token_id=end,
            pad_token_id=end,
            logits_processor=[MotionOnly()],
        )
    generated = out[0, len(prompt):].tolist()
    return {"tokens": generated, "stats": {"generated_tokens": len(generated)}}


if __name__ == "__main__":
    print(json.dumps({"http": f"127.0.0.1:{port}"}), flush=True)
    uvicorn.run(app, host="127.0.0.1", port=port, log_level="warning")
