"""Where training runs: the device, mixed precision, the process group of a `torchrun` launch,
and clean stops (wall-clock budget, SIGTERM from a scheduler or a spot instance's notice).

One process (`python train.py …`) or several (`torchrun --nproc_per_node N train.py …`, also
across nodes with `--nnodes`): torchrun sets RANK, LOCAL_RANK and WORLD_SIZE, and each process
then trains on its share of every global batch. NCCL joins GPU processes, gloo CPU ones.
"""

import os
import signal
import time

import torch
import torch.distributed as dist


class Runtime:
    def __init__(self, device="auto", amp="auto", threads=0):
        self.world = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        self.local_rank = int(os.environ.get("LOCAL_RANK", "0"))
        cuda = torch.cuda.is_available()
        if device == "cuda" and not cuda:
            raise SystemExit("--device cuda: no CUDA device is visible to PyTorch "
                             f"(torch {torch.__version__}, torch.cuda.is_available() is False); "
                             "use --device cpu or auto")
        if device not in ("auto", "cpu", "cuda"):
            raise SystemExit(f"--device {device}: expected auto, cpu or cuda")
        use_cuda = device == "cuda" or (device == "auto" and cuda)
        if use_cuda:
            torch.cuda.set_device(self.local_rank)
            self.device = torch.device("cuda", self.local_rank)
        else:
            self.device = torch.device("cpu")
            if threads:
                torch.set_num_threads(threads)
        self.amp_dtype = amp_dtype(amp, self.device)
        # fp16 needs a gradient scaler (its range is too small for small gradients); bf16 has
        # fp32's range and needs none.
        self.scaler = torch.amp.GradScaler("cuda") if self.amp_dtype == torch.float16 else None
        if self.world > 1:
            dist.init_process_group(backend="nccl" if use_cuda else "gloo")
        self.stop_requested = False
        self.started = time.time()
        signal.signal(signal.SIGTERM, self._on_signal)

    def _on_signal(self, signum, _frame):
        self.stop_requested = True

    @property
    def main(self):
        """Rank 0 alone writes checkpoints, logs, curves and exports."""
        return self.rank == 0

    def describe(self):
        amp = "off" if self.amp_dtype is None else str(self.amp_dtype).replace("torch.", "")
        name = torch.cuda.get_device_name(self.device) if self.device.type == "cuda" else "CPU"
        return (f"device {self.device} ({name}), mixed precision {amp}, {self.world} process(es)"
                + (f", {torch.get_num_threads()} threads each" if self.device.type == "cpu" else ""))

    def autocast(self):
        return torch.autocast(self.device.type, dtype=self.amp_dtype or torch.float32,
                              enabled=self.amp_dtype is not None)

    def should_stop(self, max_minutes):
        """Whether every process stops after this step: SIGTERM seen by any of them, or the
        wall-clock budget passed (decided together, or one process would wait for the others
        in the next all-reduce for ever)."""
        stop = self.stop_requested or (max_minutes > 0 and time.time() - self.started > 60 * max_minutes)
        if self.world == 1:
            return stop
        t = torch.tensor([1.0 if stop else 0.0], device=self.device)
        dist.all_reduce(t, op=dist.ReduceOp.MAX)
        return bool(t.item() > 0)

    def sum(self, values):
        """Sums a list of floats over every process."""
        if self.world == 1:
            return list(values)
        t = torch.tensor(list(values), dtype=torch.float64, device=self.device)
        dist.all_reduce(t)
        return t.tolist()

    def barrier(self):
        if self.world > 1:
            dist.barrier()

    def close(self):
        if self.world > 1:
            dist.destroy_process_group()


def amp_dtype(amp, device):
    """--amp auto: bf16 on a GPU that has it, else fp16 on a GPU; off on the CPU (bf16 autocast
    runs there, but these CPUs have no bf16 arithmetic and it is slower than fp32)."""
    if amp == "off":
        return None
    if amp == "bf16":
        if device.type == "cuda" and not torch.cuda.is_bf16_supported():
            raise SystemExit("--amp bf16: this GPU has no bf16; use --amp fp16")
        return torch.bfloat16
    if amp == "fp16":
        if device.type != "cuda":
            raise SystemExit("--amp fp16 is for GPUs (its gradient scaler is CUDA's); use --amp bf16 on the CPU")
        return torch.float16
    if amp != "auto":
        raise SystemExit(f"--amp {amp}: expected auto, off, bf16 or fp16")
    if device.type == "cuda":
        return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
    return None
