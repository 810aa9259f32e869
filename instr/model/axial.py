"""Global axial attention stages (axial-deeplab, as adapted by INSTR; spec section 1.3).

The attention span equals the feature-map extent along the axis, so the relative embeddings are
L x L and fix the paper preset's input size (480x640).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

# Logits this far below a row's maximum are clamped there before the softmax. Their weights would be
# below e^-80 ~ 2e-35, i.e. denormal floats, which x86 handles in microcode: a sharp attention row
# made the softmax 4x and the following matmuls up to 40x slower (both measured at 60x80). The
# clamp changes no weight by more than 2e-35.
SOFTMAX_FLOOR = 80.0


def softmax_without_denormals(sim: Tensor, dim: int) -> Tensor:
    """softmax(sim, dim) with every logit raised to at least max - SOFTMAX_FLOOR along ``dim``."""
    return F.softmax(torch.maximum(sim, sim.amax(dim, keepdim=True) - SOFTMAX_FLOOR), dim=dim)


def _bn_affine(bn: nn.Module) -> tuple[Tensor, Tensor]:
    """Eval-mode BatchNorm as y = a x + b per channel."""
    a = bn.weight / torch.sqrt(bn.running_var + bn.eps)
    return a, bn.bias - bn.running_mean * a


def batchnorm_over_(x: Tensor, weight: Tensor, bias: Tensor, mean: Tensor, var: Tensor, eps: float) -> Tensor:
    """Eval-mode BatchNorm with these (C,) parameters written over x (N, C, ...) and returned: ATen's
    own kernel (the bits of ``F.batch_norm``) without allocating an output. Only for a temporary
    input that nobody reads again, under inference mode."""
    empty = x.new_empty(0)
    torch.ops.aten.native_batch_norm.out(x, weight, bias, mean, var, False, 0.0, eps, out=x, save_mean=empty,
                                         save_invstd=empty)
    return x


def _batchnorm_slice_(x: Tensor, bn: nn.Module, channels: slice) -> Tensor:
    """Eval-mode ``bn`` restricted to ``channels``, written over x (N, C', ...) and returned: the
    same kernel as the whole BN, so the same bits on those channels."""
    # Contiguous parameters: with strided ones ATen takes another kernel and rounds differently.
    w, b, mean, var = (t[channels].contiguous() for t in (bn.weight, bn.bias, bn.running_mean, bn.running_var))
    return batchnorm_over_(x, w, b, mean, var, bn.eps)


class AxialAttention(nn.Module):
    """Position-sensitive self-attention along one axis.

    Args:
        planes: in = out channels; G groups of gp = planes / G channels.
        length: L, the extent of the attended axis (relative embeddings are (2gp, 2L-1)).
        width: attend along W (True) or H (False).
        stride: 2 average-pools both axes afterwards (only the width block of a stage's block 0).
    Forward: (N, C, H, W) -> (N, C, H/s, W/s).
    """

    def __init__(self, planes: int, length: int, groups: int = 8, stride: int = 1, width: bool = False):
        super().__init__()
        self.planes, self.groups, self.length = planes, groups, length
        self.gp = planes // groups
        self.width, self.stride = width, stride
        self.qkv_transform = nn.Conv1d(planes, planes * 2, kernel_size=1, bias=False)
        self.bn_qkv = nn.BatchNorm1d(planes * 2)
        self.bn_similarity = nn.BatchNorm2d(groups * 3)
        self.bn_output = nn.BatchNorm1d(planes * 2)
        self.relative = nn.Parameter(torch.randn(self.gp * 2, length * 2 - 1) * (1.0 / self.gp) ** 0.5)
        i = torch.arange(length).view(-1, 1)
        j = torch.arange(length).view(1, -1)
        # Persistent: the released checkpoint stores it (i - j + L - 1, row-major).
        self.register_buffer("flatten_index", (i - j + length - 1).flatten())
        nn.init.normal_(self.qkv_transform.weight, 0.0, (1.0 / planes) ** 0.5)
        self.fused = False

    @torch.no_grad()
    def fuse_batchnorm(self) -> None:
        """Inference only: fold the three BatchNorms into the weights (same function up to rounding).

        bn_qkv goes into the qkv conv. bn_similarity scales each of qk / qr / kr per group and adds a
        per-group constant, which the softmax over j ignores: the scales move onto k, q and k. bn_output
        scales sv and sve per output channel and adds a constant: sv's scale goes into the conv's v
        rows, sve's is applied to sve, the constants become one bias. The cat + BN + sum of the
        published arithmetic (two tensors of 2-3x the output size) disappear.
        """
        if self.fused:
            return
        from torch.nn.utils.fusion import fuse_conv_bn_eval

        g, gp = self.groups, self.gp
        conv = fuse_conv_bn_eval(self.qkv_transform.eval(), self.bn_qkv.eval())
        a_out, b_out = _bn_affine(self.bn_output)
        rows = conv.weight.view(g, 2 * gp, -1)
        bias = conv.bias.view(g, 2 * gp)
        sv_scale = a_out[0::2].view(g, gp)
        rows[:, gp:] *= sv_scale[..., None]
        bias[:, gp:] *= sv_scale
        self.qkv_transform, self.bn_qkv = conv, nn.Identity()
        a_sim, _ = _bn_affine(self.bn_similarity)
        self.register_buffer("sim_scale", a_sim.view(3, g, 1, 1).clone(), persistent=False)
        self.register_buffer("sve_scale", a_out[1::2].view(g, gp, 1).clone(), persistent=False)
        self.register_buffer("out_bias", (b_out[0::2] + b_out[1::2]).view(-1, 1).clone(), persistent=False)
        self.bn_similarity, self.bn_output = nn.Identity(), nn.Identity()
        self.fused = True

    def _published_inference(self, q: Tensor, k: Tensor, v: Tensor, q_emb: Tensor, k_emb: Tensor,
                             v_emb: Tensor) -> Tensor:
        """The published arithmetic bit for bit, without its concatenations: each of qk / qr / kr
        gets its slice of bn_similarity written over it and the three are summed in the published
        order; sv and sve get the even / odd channels of bn_output and are added. The same kernels
        on the same values (the chaotic parity weights would show any rounding change), 2-3
        tensors of the similarity's size fewer. (M, G, gp/2 | gp, L) inputs -> (M, planes, L)."""
        g = self.groups
        qk = torch.matmul(q.transpose(2, 3), k)
        # contiguous: BatchNorm on a strided tensor takes another kernel (other bits); einsum may
        # return a permuted view
        qr = torch.einsum("bgci,cij->bgij", q, q_emb).contiguous()
        kr = torch.einsum("bgci,cij->bgij", k, k_emb).transpose(2, 3).contiguous()
        sim = _batchnorm_slice_(qk, self.bn_similarity, slice(0, g))
        sim += _batchnorm_slice_(qr, self.bn_similarity, slice(g, 2 * g))
        sim += _batchnorm_slice_(kr, self.bn_similarity, slice(2 * g, 3 * g))
        sim = softmax_without_denormals(sim, 3)
        m = sim.shape[0]
        sv = torch.matmul(v, sim.transpose(2, 3)).reshape(m, self.planes, -1)
        sve = torch.einsum("bgij,cij->bgci", sim, v_emb).contiguous().view(m, self.planes, -1)
        out = _batchnorm_slice_(sv, self.bn_output, slice(0, None, 2))
        out += _batchnorm_slice_(sve, self.bn_output, slice(1, None, 2))
        return out

    def _folded_qkv(self, x: Tensor) -> Tensor:
        """The folded qkv conv as one GEMM over the whole (N, C, H, W) map, folded to the attention's
        batch afterwards: (N*other, 2C, L). The 1x1 Conv1d on the permuted copy of x took 76 against
        40 ms for this at 512 channels and 60x80 (the paper's first layer3 block, measured)."""
        n, c, h, w = x.shape
        conv = self.qkv_transform
        y = torch.baddbmm(conv.bias.view(1, 2 * c, 1).expand(n, 2 * c, h * w), conv.weight.view(1, 2 * c, c).expand(n, -1, -1),
                          x.reshape(n, c, h * w)).view(n, 2 * c, h, w)
        y = y.permute(0, 2, 1, 3) if self.width else y.permute(0, 3, 1, 2)
        return y.reshape(-1, 2 * c, y.shape[-1])

    def forward(self, x: Tensor) -> Tensor:
        n, c, h, w = x.shape
        length = w if self.width else h
        if length != self.length:
            raise ValueError(f"axial attention built for length {self.length}, got {length}")
        other = h if self.width else w
        g, gp = self.groups, self.gp
        if self.fused:
            qkv = self._folded_qkv(x).view(n * other, g, 2 * gp, length)
        else:
            # Fold the other axis into the batch: (N*W, C, H) for height, (N*H, C, W) for width.
            x = x.permute(0, 2, 1, 3) if self.width else x.permute(0, 3, 1, 2)
            x = x.reshape(n * other, c, length)
            qkv = self.bn_qkv(self.qkv_transform(x)).view(n * other, g, 2 * gp, length)
        q, k, v = torch.split(qkv, [gp // 2, gp // 2, gp], dim=2)
        emb = self.relative.index_select(1, self.flatten_index).view(2 * gp, length, length)
        q_emb, k_emb, v_emb = torch.split(emb, [gp // 2, gp // 2, gp], dim=0)

        if self.fused:
            s = self.sim_scale
            sim = torch.matmul(q.transpose(2, 3), k * s[0])
            sim = sim + torch.einsum("bgci,cij->bgij", q * s[1], q_emb)
            sim = sim + torch.einsum("bgci,cij->bgij", k * s[2], k_emb).transpose(2, 3)
            sim = softmax_without_denormals(sim, 3)
            out = torch.matmul(v, sim.transpose(2, 3)) + torch.einsum("bgij,cij->bgci", sim, v_emb) * self.sve_scale
            out = out.view(n, other, self.planes, length) + self.out_bias
        elif not self.training and torch.is_inference_mode_enabled():
            out = self._published_inference(q, k, v, q_emb, k_emb, v_emb).view(n, other, self.planes, length)
        else:
            qk = torch.matmul(q.transpose(2, 3), k)  # (M, G, L, L): sum_c q[c,i] k[c,j]
            qr = torch.einsum("bgci,cij->bgij", q, q_emb)
            kr = torch.einsum("bgci,cij->bgij", k, k_emb).transpose(2, 3)
            sim = torch.cat([qk, qr, kr], dim=1)  # channel order: all qk groups, then qr, then kr
            sim = self.bn_similarity(sim).view(-1, 3, g, length, length).sum(dim=1)
            sim = softmax_without_denormals(sim, 3)  # the published code has no 1/sqrt(d) scaling
            sv = torch.matmul(v, sim.transpose(2, 3))  # (M, G, gp, L)
            sve = torch.einsum("bgij,cij->bgci", sim, v_emb)
            # Concatenate on the LAST axis and reinterpret: bn_output channel 2m = sv_m, 2m+1 = sve_m.
            out = torch.cat([sv, sve], dim=-1).reshape(n * other, 2 * self.planes, length)
            out = self.bn_output(out).view(n, other, self.planes, 2, length).sum(dim=-2)
        out = out.permute(0, 2, 1, 3) if self.width else out.permute(0, 2, 3, 1)
        if self.stride > 1:
            out = F.avg_pool2d(out, self.stride, self.stride)
        return out.contiguous()


class AxialBlock(nn.Module):
    """conv_down -> height attention -> width attention -> conv_up, residual. expansion = 2.

    (N, inplanes, H, W) -> (N, 2 * planes, H/s, W/s); ``size`` is the (H, W) this block sees.
    """

    expansion = 2

    def __init__(self, inplanes: int, planes: int, size: tuple[int, int], stride: int = 1,
                 downsample: nn.Module | None = None, groups: int = 8):
        super().__init__()
        self.conv_down = nn.Conv2d(inplanes, planes, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.height_block = AxialAttention(planes, size[0], groups=groups)
        self.width_block = AxialAttention(planes, size[1], groups=groups, stride=stride, width=True)
        self.conv_up = nn.Conv2d(planes, planes * self.expansion, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes * self.expansion)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv_down(x)))
        out = self.relu(self.width_block(self.height_block(out)))
        out = self.bn2(self.conv_up(out))
        out += identity  # in place: one buffer less
        return self.relu(out)


def make_axial_stage(inplanes: int, planes: int, blocks: int, size: tuple[int, int], stride: int) -> nn.Sequential:
    """``_make_axatt_layer``: block 0 sees ``size`` and strides; the rest see size / stride."""
    out = planes * AxialBlock.expansion
    downsample = None
    if stride != 1 or inplanes != out:
        downsample = nn.Sequential(nn.Conv2d(inplanes, out, 1, stride=stride, bias=False), nn.BatchNorm2d(out))
    layers = [AxialBlock(inplanes, planes, size, stride, downsample)]
    inner = (size[0] // stride, size[1] // stride)
    layers += [AxialBlock(out, planes, inner) for _ in range(1, blocks)]
    return nn.Sequential(*layers)
