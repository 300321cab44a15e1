"""Reference numbers for orla-models' tests, computed with PyTorch Geometric's GATConv and torch.optim.Adam.

Run once by hand (not in CI: it needs torch + torch_geometric):
    python3 -m venv /tmp/peer && /tmp/peer/bin/pip install torch==2.15.0 torch-geometric numpy
    /tmp/peer/bin/python models/reference/gat_reference.py
and paste the printed arrays into the Rust tests named in each section. Weights are drawn from
torch's RNG, rounded to 4 decimals (so the Rust side can hold them exactly as literals), and the
outputs are computed from the rounded values.
"""
import torch
import torch.nn.functional as F
from torch_geometric.nn import GATConv

torch.manual_seed(0)


def r4(t):
    return torch.round(t * 1e4) / 1e4


def rust(name, t):
    vals = ", ".join(f"{v:.7}" for v in t.detach().flatten().tolist())
    print(f"const {name}: [f32; {t.numel()}] = [{vals}];")


def complete_graph(n, offset=0):
    src = [offset + j for i in range(n) for j in range(n) if i != j]
    dst = [offset + i for i in range(n) for j in range(n) if i != j]
    return torch.tensor([src, dst])  # PyG adds the self loops (add_self_loops=True)


def set_conv(conv, prefix):
    """Rounds a GATConv's parameters and prints them under orla's names (att as (H, O))."""
    with torch.no_grad():
        conv.lin.weight.copy_(r4(torch.randn_like(conv.lin.weight) * 0.5))
        conv.att_src.copy_(r4(torch.randn_like(conv.att_src) * 0.5))
        conv.att_dst.copy_(r4(torch.randn_like(conv.att_dst) * 0.5))
        conv.bias.copy_(r4(torch.randn_like(conv.bias) * 0.1))
    rust(f"{prefix}_LIN", conv.lin.weight)
    rust(f"{prefix}_ATT_SRC", conv.att_src)
    rust(f"{prefix}_ATT_DST", conv.att_dst)
    rust(f"{prefix}_BIAS", conv.bias)


# --- gat.rs tests: one GATConv layer, 3 nodes x 4 features, 2 heads of 3 channels ---------------
print("// gat::tests::layer_matches_pyg_gatconv")
x = r4(torch.randn(3, 4))
rust("X", x)
ei = complete_graph(3)
for concat in (True, False):
    conv = GATConv(4, 3, heads=2, concat=concat)
    tag = "CAT" if concat else "MEAN"
    set_conv(conv, tag)
    rust(f"{tag}_OUT", conv(x, ei))

# --- gat_models.rs test: GatDuelingDqn end to end, hidden 4, 1 head, 2 actions, graphs of 3 and 2 nodes
print("// gat_models::tests::dueling_dqn_matches_pyg_reference")
xs = r4(torch.randn(5, 3))  # nodes 0-2: graph 0, nodes 3-4: graph 1
rust("DQN_X", xs)
ei = torch.cat([complete_graph(3), complete_graph(2, 3)], dim=1)
batch = torch.tensor([0, 0, 0, 1, 1])
g0, g1 = GATConv(3, 4), GATConv(4, 4)
set_conv(g0, "G0")
set_conv(g1, "G1")
mlp = {}
for name, (i, o) in {"V0": (4, 5), "V2": (5, 1), "A0": (4, 5), "A2": (5, 2)}.items():
    lin = torch.nn.Linear(i, o)
    with torch.no_grad():
        lin.weight.copy_(r4(torch.randn_like(lin.weight) * 0.5))
        lin.bias.copy_(r4(torch.randn_like(lin.bias) * 0.1))
    rust(f"{name}_W", lin.weight)
    rust(f"{name}_B", lin.bias)
    mlp[name] = lin
h = F.elu(g1(F.elu(g0(xs, ei)), ei))
ge = torch.stack([h[batch == b].max(0).values for b in range(2)])
v = mlp["V2"](F.leaky_relu(mlp["V0"](ge)))
a = mlp["A2"](F.leaky_relu(mlp["A0"](ge)))
rust("DQN_Q", v + a - a.mean(1, keepdim=True))

# --- optim.rs test: torch.optim.Adam, three steps ---------------------------------------------
print("// optim::tests::matches_pytorch_adam")
p = torch.tensor([[1.0, -2.0], [0.5, 3.0]], requires_grad=True)
c = torch.tensor([[0.5, 0.1], [-1.0, 0.0]])
opt = torch.optim.Adam([p], lr=0.1)
for _ in range(3):
    opt.zero_grad()
    ((c * p).sum() + (p**2).sum() / 2).backward()
    opt.step()
rust("TORCH_ADAM", p)
