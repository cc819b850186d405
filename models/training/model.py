"""FisheyeDetNet: a ResNet18 encoder, a YOLOv3-style decoder at strides 8/16/32, and one
representation block per representation (paper Fig. 3).

`width` scales every channel count (1.0 is the paper's ResNet18: 64-128-256-512; `head_width`
can set the decoder's apart: YOLOv3's full 512-256-128 decoder on ResNet18 is 32 M parameters,
while the paper's whole network is ~13 M, which a decoder at 0.3125 gives); at width 1.0
the encoder is torchvision's own `resnet18(weights=None)` (no pretrained weights can be downloaded
here). Several representation blocks can share one encoder and decoder: `reps` names them, and
`export.py` writes one ONNX graph per block (encoder + decoder + that block), which is exactly
the single-representation network of the paper.

Each block outputs, per scale, the contract's raw head: A·(5 + C + K) channels (models/README.md).
"""

import torch
import torch.nn.functional as F
from torch import nn
from torchvision.models import resnet18
from torchvision.models.resnet import BasicBlock

from reps import extra_channels

def cbl(cin, cout, k=1, s=1):
    """Conv + BatchNorm + LeakyReLU(0.1), YOLOv3's unit."""
    return nn.Sequential(nn.Conv2d(cin, cout, k, s, k // 2, bias=False), nn.BatchNorm2d(cout), nn.LeakyReLU(0.1, inplace=True))


class Encoder(nn.Module):
    """ResNet18 without its classifier; returns the stride 8, 16, 32 features."""

    def __init__(self, width: float):
        super().__init__()
        if width == 1.0:
            net = resnet18(weights=None)
        else:
            net = _narrow_resnet18(width)
        self.stem = nn.Sequential(net.conv1, net.bn1, net.relu, net.maxpool)
        self.layer1, self.layer2, self.layer3, self.layer4 = net.layer1, net.layer2, net.layer3, net.layer4
        self.channels = [net.layer2[-1].conv2.out_channels, net.layer3[-1].conv2.out_channels, net.layer4[-1].conv2.out_channels]

    def forward(self, x):
        x = self.layer1(self.stem(x))
        c3 = self.layer2(x)
        c4 = self.layer3(c3)
        c5 = self.layer4(c4)
        return c3, c4, c5


def _narrow_resnet18(width: float):
    """torchvision's ResNet18 layout (BasicBlock ×2 per stage) with scaled channel counts."""
    from torchvision.models.resnet import ResNet

    class Narrow(ResNet):
        def __init__(self):
            nn.Module.__init__(self)
            self._norm_layer = nn.BatchNorm2d
            self.dilation, self.groups, self.base_width = 1, 1, 64
            w = [max(8, int(round(c * width))) for c in (64, 128, 256, 512)]
            self.inplanes = w[0]
            self.conv1 = nn.Conv2d(3, w[0], 7, 2, 3, bias=False)
            self.bn1 = nn.BatchNorm2d(w[0])
            self.relu = nn.ReLU(inplace=True)
            self.maxpool = nn.MaxPool2d(3, 2, 1)
            self.layer1 = self._make_layer(BasicBlock, w[0], 2)
            self.layer2 = self._make_layer(BasicBlock, w[1], 2, stride=2)
            self.layer3 = self._make_layer(BasicBlock, w[2], 2, stride=2)
            self.layer4 = self._make_layer(BasicBlock, w[3], 2, stride=2)
            for m in self.modules():
                if isinstance(m, nn.Conv2d):
                    nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    return Narrow()


def conv_set(cin, c):
    """YOLOv3's five-layer block: 1×1 c, 3×3 2c, 1×1 c, 3×3 2c, 1×1 c."""
    return nn.Sequential(cbl(cin, c), cbl(c, 2 * c, 3), cbl(2 * c, c), cbl(c, 2 * c, 3), cbl(2 * c, c))


class Decoder(nn.Module):
    """YOLOv3's top-down path: stride 32 → 16 → 8, upsampling to the skip's own size (odd
    feature maps such as 5×9 at 144×272 are not exactly half of the next)."""

    def __init__(self, channels, width: float):
        super().__init__()
        c3, c4, c5 = channels
        n5, n4, n3 = (max(16, int(round(c * width))) for c in (512, 256, 128))
        self.set5 = conv_set(c5, n5)
        self.lat5 = cbl(n5, n4)
        self.set4 = conv_set(c4 + n4, n4)
        self.lat4 = cbl(n4, n3)
        self.set3 = conv_set(c3 + n3, n3)
        self.channels = [n3, n4, n5]

    def forward(self, feats):
        c3, c4, c5 = feats
        p5 = self.set5(c5)
        u = F.interpolate(self.lat5(p5), size=c4.shape[-2:], mode="nearest")
        p4 = self.set4(torch.cat([u, c4], 1))
        u = F.interpolate(self.lat4(p4), size=c3.shape[-2:], mode="nearest")
        p3 = self.set3(torch.cat([u, c3], 1))
        return p3, p4, p5


class RepresentationBlock(nn.Module):
    """Per scale: 3×3 conv (2c) then the 1×1 output conv to A·(5 + C + K) raw channels."""

    def __init__(self, channels, anchors_per_scale: int, classes: int, extra: int):
        super().__init__()
        self.cpa = 5 + classes + extra
        self.heads = nn.ModuleList(
            nn.Sequential(cbl(c, 2 * c, 3), nn.Conv2d(2 * c, anchors_per_scale * self.cpa, 1)) for c in channels
        )
        for h in self.heads:
            out = h[-1]
            nn.init.normal_(out.weight, 0.0, 0.01)
            b = out.bias.detach().view(anchors_per_scale, self.cpa)
            b.zero_()
            b[:, 4] = -4.6  # objectness prior ≈ 0.01 (focal-loss paper's prior), stable start

    def forward(self, feats):
        return [h(f) for h, f in zip(self.heads, feats)]


class FisheyeDetNet(nn.Module):
    def __init__(self, reps, classes=2, anchors_per_scale=3, width=1.0, head_width=None):
        super().__init__()
        self.reps = list(reps)
        self.encoder = Encoder(width)
        # The decoder's own width (YOLOv3's 512-256-128 × head_width); the encoder's by default.
        self.decoder = Decoder(self.encoder.channels, width if head_width is None else head_width)
        self.blocks = nn.ModuleDict({r: RepresentationBlock(self.decoder.channels, anchors_per_scale, classes, extra_channels(r)) for r in self.reps})

    def forward(self, x):
        feats = self.decoder(self.encoder(x))
        return {r: b(feats) for r, b in self.blocks.items()}


class SingleRepresentation(nn.Module):
    """Encoder + decoder + one block: the graph that is exported (outputs = the three heads)."""

    def __init__(self, net: FisheyeDetNet, rep: str):
        super().__init__()
        self.encoder, self.decoder, self.block = net.encoder, net.decoder, net.blocks[rep]

    def forward(self, images):
        h8, h16, h32 = self.block(self.decoder(self.encoder(images)))
        return h8, h16, h32
