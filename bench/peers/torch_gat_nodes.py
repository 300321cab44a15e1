"""The peer of `orla bench scale`'s GAT curve: orla's G-GAT Double-DQN update in PyTorch, in the
dense form a PyTorch user would write for small complete graphs, at several node counts.

    python torch_gat_nodes.py THREADS N [N ...]

For each N, a batch of 32 graphs of exactly N nodes with 9 features: two GAT layers (hidden 128,
4 heads of 32 channels concatenated, attention over every node and itself, LeakyReLU 0.2, ELU
after each layer), a max over the nodes, dueling heads (128 hidden, LeakyReLU 0.01), and one Double-DQN update
(online net on s and s', target net on s', Huber loss, gradient norm clipped at 10, Adam). Prints
one line `update_ms_nodes=N MILLISECONDS` per N (the median of 5 timed windows).
"""
import statistics
import sys
import time

import torch
import torch.nn as nn
import torch.nn.functional as F


class GatLayer(nn.Module):
    def __init__(self, fan_in, hidden, heads):
        super().__init__()
        self.heads, self.width = heads, hidden // heads
        self.lin = nn.Linear(fan_in, hidden, bias=False)
        self.att_src = nn.Parameter(torch.randn(heads, self.width) * 0.1)
        self.att_dst = nn.Parameter(torch.randn(heads, self.width) * 0.1)
        self.bias = nn.Parameter(torch.zeros(hidden))

    def forward(self, x):  # x: (B, N, F), every node real
        b, n, _ = x.shape
        wh = self.lin(x).view(b, n, self.heads, self.width)
        src = (wh * self.att_src).sum(-1)  # (B, N, H)
        dst = (wh * self.att_dst).sum(-1)
        scores = F.leaky_relu(dst.unsqueeze(2) + src.unsqueeze(1), 0.2)  # (B, i, j, H)
        alpha = torch.softmax(scores, dim=2)
        out = torch.einsum("bijh,bjhc->bihc", alpha, wh).reshape(b, n, -1)
        return out + self.bias


class DuelingGat(nn.Module):
    def __init__(self, features=9, hidden=128, heads=4, actions=3):
        super().__init__()
        self.g0 = GatLayer(features, hidden, heads)
        self.g1 = GatLayer(hidden, hidden, heads)
        self.value = nn.Sequential(nn.Linear(hidden, 128), nn.LeakyReLU(0.01), nn.Linear(128, 1))
        self.advantage = nn.Sequential(nn.Linear(hidden, 128), nn.LeakyReLU(0.01), nn.Linear(128, actions))

    def forward(self, x):
        h = F.elu(self.g1(F.elu(self.g0(x)))).max(dim=1).values
        a = self.advantage(h)
        return self.value(h) + a - a.mean(dim=1, keepdim=True)


def update_ms(nodes, seconds=2.0, windows=5):
    torch.manual_seed(nodes)
    online, target = DuelingGat(), DuelingGat()
    target.load_state_dict(online.state_dict())
    opt = torch.optim.Adam(online.parameters(), lr=2.5e-4)
    s, s2 = torch.randn(32, nodes, 9), torch.randn(32, nodes, 9)
    action = torch.randint(0, 3, (32,))
    reward = torch.randn(32)

    def step():
        q = online(s).gather(1, action[:, None]).squeeze(1)
        with torch.no_grad():
            best = online(s2).argmax(dim=1, keepdim=True)
            y = reward + 0.99 * target(s2).gather(1, best).squeeze(1)
        loss = F.smooth_l1_loss(q, y)
        opt.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(online.parameters(), 10.0)
        opt.step()

    for _ in range(3):
        step()
    times = []
    for _ in range(windows):
        t0, n = time.perf_counter(), 0
        while time.perf_counter() - t0 < seconds / windows or n < 2:
            step()
            n += 1
        times.append((time.perf_counter() - t0) * 1e3 / n)
    return statistics.median(times)


def main():
    torch.set_num_threads(int(sys.argv[1]))
    for nodes in map(int, sys.argv[2:]):
        print(f"update_ms_nodes={nodes} {update_ms(nodes):.4f}", flush=True)


if __name__ == "__main__":
    main()
