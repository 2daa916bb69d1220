// osd_fvar: OpenSubdiv's face-varying (UV) limit at ptex queries, for ccjax's tests of
// ccjax.evaluate_uv. Linked against Debian's OpenSubdiv 3.5 (libosd-dev); our own code, no
// OpenSubdiv source copied.
//
// Catmull-Clark, adaptive isolation (--level, default 10) considering the face-varying
// channel, Gregory-basis end caps, double precision, smooth face-varying patches
// (generateFVarLegacyLinearPatches = false), useInfSharpPatch.
//
// Usage: osd_fvar CAGE.obj --fvar MODE --queries Q.txt --out OUT.txt [--level L]
//                 [--edge-and-corner]
// MODE: OpenSubdiv's FVarLinearInterpolation number (0 none, 1 corners only, 2 corners
// plus 1, 3 corners plus 2, 4 boundaries, 5 all). Queries: lines "ptexface u v". Output:
// per query "face u v  s t  ds/du dt/du  ds/dv dt/dv" (%.17g).
// Cage OBJ: "v", "vt", "f v/t ..." (every face with vt), "t crease 2/1/0 a b s",
// "t corner 1/1/0 v s"; other lines ignored.

#include <opensubdiv/far/topologyDescriptor.h>
#include <opensubdiv/far/topologyRefinerFactory.h>
#include <opensubdiv/far/primvarRefiner.h>
#include <opensubdiv/far/patchTableFactory.h>
#include <opensubdiv/far/patchMap.h>

#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

using namespace OpenSubdiv;

struct UV {
    double p[2];
    void Clear(void * = 0) { p[0] = p[1] = 0.0; }
    void AddWithWeight(UV const &s, double w) { p[0] += w * s.p[0]; p[1] += w * s.p[1]; }
};

struct Cage {
    int nv = 0;
    std::vector<double> uv;
    std::vector<int> sizes, vi, ti, creasePairs, cornerIds;
    std::vector<float> creaseSharp, cornerSharp;
};

static Cage read_obj(std::string const &path) {
    std::ifstream in(path);
    if (!in) throw std::runtime_error("cannot open " + path);
    Cage c;
    std::string line;
    while (std::getline(in, line)) {
        std::istringstream ss(line);
        std::string tag;
        if (!(ss >> tag)) continue;
        if (tag == "v") {
            ++c.nv;
        } else if (tag == "vt") {
            double a, b;
            ss >> a >> b;
            c.uv.push_back(a); c.uv.push_back(b);
        } else if (tag == "f") {
            std::string tok;
            int n = 0;
            while (ss >> tok) {
                size_t s = tok.find('/');
                if (s == std::string::npos) throw std::runtime_error("a face without vt");
                int i = std::atoi(tok.substr(0, s).c_str());
                int t = std::atoi(tok.substr(s + 1).c_str());
                c.vi.push_back(i < 0 ? c.nv + i : i - 1);
                c.ti.push_back(t < 0 ? (int)c.uv.size() / 2 + t : t - 1);
                ++n;
            }
            c.sizes.push_back(n);
        } else if (tag == "t") {
            std::string name, counts;
            ss >> name >> counts;
            if (name == "crease" && counts == "2/1/0") {
                int a, b; float w;
                ss >> a >> b >> w;
                c.creasePairs.push_back(a); c.creasePairs.push_back(b); c.creaseSharp.push_back(w);
            } else if (name == "corner" && counts == "1/1/0") {
                int a; float w;
                ss >> a >> w;
                c.cornerIds.push_back(a); c.cornerSharp.push_back(w);
            }
        }
    }
    return c;
}

int main(int argc, char **argv) {
    try {
        if (argc < 2) {
            std::fprintf(stderr, "usage: %s CAGE.obj --fvar MODE --queries Q.txt --out OUT.txt "
                                 "[--level L] [--edge-and-corner]\n", argv[0]);
            return 2;
        }
        std::string cagePath = argv[1], qpath, opath;
        int level = 10, mode = 2;
        bool edgeCorner = false;
        for (int i = 2; i < argc; ++i) {
            std::string a = argv[i];
            auto next = [&]() -> std::string {
                if (i + 1 >= argc) throw std::runtime_error("missing value after " + a);
                return argv[++i];
            };
            if (a == "--level") level = std::atoi(next().c_str());
            else if (a == "--fvar") mode = std::atoi(next().c_str());
            else if (a == "--queries") qpath = next();
            else if (a == "--out") opath = next();
            else if (a == "--edge-and-corner") edgeCorner = true;
            else throw std::runtime_error("unknown argument " + a);
        }
        if (mode < 0 || mode > 5) throw std::runtime_error("--fvar must be 0..5");
        Cage cage = read_obj(cagePath);
        Sdc::Options sdc;
        sdc.SetVtxBoundaryInterpolation(edgeCorner ? Sdc::Options::VTX_BOUNDARY_EDGE_AND_CORNER
                                                   : Sdc::Options::VTX_BOUNDARY_EDGE_ONLY);
        sdc.SetFVarLinearInterpolation((Sdc::Options::FVarLinearInterpolation)mode);
        Far::TopologyDescriptor desc;
        desc.numVertices = cage.nv;
        desc.numFaces = (int)cage.sizes.size();
        desc.numVertsPerFace = cage.sizes.data();
        desc.vertIndicesPerFace = cage.vi.data();
        desc.numCreases = (int)cage.creaseSharp.size();
        desc.creaseVertexIndexPairs = cage.creasePairs.data();
        desc.creaseWeights = cage.creaseSharp.data();
        desc.numCorners = (int)cage.cornerSharp.size();
        desc.cornerVertexIndices = cage.cornerIds.data();
        desc.cornerWeights = cage.cornerSharp.data();
        Far::TopologyDescriptor::FVarChannel channel;
        channel.numValues = (int)cage.uv.size() / 2;
        channel.valueIndices = cage.ti.data();
        desc.numFVarChannels = 1;
        desc.fvarChannels = &channel;
        Far::TopologyRefiner *refiner = Far::TopologyRefinerFactory<Far::TopologyDescriptor>::Create(
            desc, Far::TopologyRefinerFactory<Far::TopologyDescriptor>::Options(Sdc::SCHEME_CATMARK, sdc));
        if (!refiner) throw std::runtime_error("TopologyRefinerFactory failed");
        Far::PatchTableFactory::Options po(level);
        po.SetEndCapType(Far::PatchTableFactory::Options::ENDCAP_GREGORY_BASIS);
        po.SetPatchPrecision<double>();
        po.SetFVarPatchPrecision<double>();
        po.useInfSharpPatch = true;
        po.generateFVarTables = true;
        po.generateFVarLegacyLinearPatches = false;
        int ch = 0;
        po.numFVarChannels = 1;
        po.fvarChannelIndices = &ch;
        Far::TopologyRefiner::AdaptiveOptions ao = po.GetRefineAdaptiveOptions();
        ao.considerFVarChannels = true;
        refiner->RefineAdaptive(ao);
        Far::PatchTable const *table = Far::PatchTableFactory::Create(*refiner, po);
        Far::PatchMap map(*table);
        // the face-varying values of every level, then the channel's local (end-cap) points
        int total = 0;
        for (int l = 0; l <= refiner->GetMaxLevel(); ++l) total += refiner->GetLevel(l).GetNumFVarValues(0);
        int nloc = table->GetNumLocalPointsFaceVarying(0);
        std::vector<UV> vals(total + nloc);
        for (int i = 0; i < channel.numValues; ++i) {
            vals[i].p[0] = cage.uv[2 * i];
            vals[i].p[1] = cage.uv[2 * i + 1];
        }
        Far::PrimvarRefinerReal<double> pr(*refiner);
        UV *src = vals.data();
        for (int l = 1; l <= refiner->GetMaxLevel(); ++l) {
            UV *dst = src + refiner->GetLevel(l - 1).GetNumFVarValues(0);
            pr.InterpolateFaceVarying(l, src, dst, 0);
            src = dst;
        }
        if (nloc)
            table->GetLocalPointFaceVaryingStencilTable<double>(0)->UpdateValues(vals.data(), vals.data() + total);
        std::ifstream qin(qpath);
        if (!qin) throw std::runtime_error("cannot open " + qpath);
        FILE *out = std::fopen(opath.c_str(), "w");
        if (!out) throw std::runtime_error("cannot write " + opath);
        int f;
        double u, v;
        double w[3][20];
        while (qin >> f >> u >> v) {
            Far::PatchTable::PatchHandle const *h = map.FindPatch(f, u, v);
            if (!h) throw std::runtime_error("no patch for query");
            table->EvaluateBasisFaceVarying(*h, u, v, w[0], w[1], w[2], 0, 0, 0, 0);
            Far::ConstIndexArray cvs = table->GetPatchFVarValues(*h, 0);
            double o[6] = {0, 0, 0, 0, 0, 0};
            for (int c = 0; c < cvs.size(); ++c)
                for (int d = 0; d < 3; ++d) {
                    o[2 * d] += w[d][c] * vals[cvs[c]].p[0];
                    o[2 * d + 1] += w[d][c] * vals[cvs[c]].p[1];
                }
            std::fprintf(out, "%d %.17g %.17g", f, u, v);
            for (double x : o) std::fprintf(out, " %.17g", x);
            std::fprintf(out, "\n");
        }
        std::fclose(out);
    } catch (std::exception const &e) {
        std::fprintf(stderr, "osd_fvar: %s\n", e.what());
        return 1;
    }
    return 0;
}
