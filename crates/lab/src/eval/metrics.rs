//! The evaluation metrics: translation scores (BLEU@1..4, ROUGE-L), the generative scores of
//! HumanML3D's protocol (Diversity, MMod, FID) and the small linear algebra FID needs.
//!
//! Every function takes plain slices and returns `None` (never panics) where a metric is
//! undefined for its input: too few samples, vectors of different lengths, non-finite values.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Words of a sentence as BLEU and ROUGE see them: lower case, split on white space, with
/// punctuation stripped from both ends of each word ("left," -> "left", "1.5" stays).
pub fn tokenize(text: &str) -> Vec<String> {
    text.split_whitespace()
        .map(|w| {
            w.trim_matches(|c: char| !c.is_alphanumeric())
                .to_lowercase()
        })
        .filter(|w| !w.is_empty())
        .collect()
}

/// Corpus BLEU@1 .. BLEU@4, each in [0, 1].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bleu {
    /// `scores[n - 1]` is BLEU@n.
    pub scores: [f64; 4],
}

impl Bleu {
    pub fn at(&self, n: usize) -> f64 {
        self.scores[n.clamp(1, 4) - 1]
    }
}

fn ngram_counts(words: &[String], n: usize) -> std::collections::HashMap<&[String], usize> {
    let mut counts = std::collections::HashMap::new();
    if n > 0 && words.len() >= n {
        for gram in words.windows(n) {
            *counts.entry(gram).or_insert(0) += 1;
        }
    }
    counts
}

/// Corpus-level BLEU (Papineni et al. 2002), as `nltk.corpus_bleu` and pycocoevalcap compute
/// it without smoothing: clipped n-gram matches and candidate n-grams are summed over the
/// corpus, BLEU@N = BP * exp(mean_{n<=N} log p_n), and the brevity penalty
/// BP = min(1, exp(1 - r / c)) uses c = total candidate length and r = the sum of each
/// candidate's closest reference length (the shorter one on ties). Any p_n = 0 gives
/// BLEU@N = 0. Pairs beyond the shorter of the two lists are ignored; `None` when there is no
/// candidate with a reference.
pub fn corpus_bleu(candidates: &[Vec<String>], references: &[Vec<Vec<String>>]) -> Option<Bleu> {
    let mut matches = [0usize; 4];
    let mut totals = [0usize; 4];
    let (mut cand_len, mut ref_len) = (0usize, 0usize);
    let mut pairs = 0;
    for (cand, refs) in candidates.iter().zip(references) {
        if refs.is_empty() {
            continue;
        }
        pairs += 1;
        cand_len += cand.len();
        ref_len += refs
            .iter()
            .map(Vec::len)
            .min_by_key(|&len| (len.abs_diff(cand.len()), len))
            .unwrap_or(0);
        for n in 1..=4 {
            let cand_counts = ngram_counts(cand, n);
            let mut max_ref: std::collections::HashMap<&[String], usize> = Default::default();
            for r in refs {
                for (gram, count) in ngram_counts(r, n) {
                    let entry = max_ref.entry(gram).or_insert(0);
                    *entry = (*entry).max(count);
                }
            }
            for (gram, count) in &cand_counts {
                matches[n - 1] += (*count).min(max_ref.get(gram).copied().unwrap_or(0));
            }
            totals[n - 1] += cand.len().saturating_sub(n - 1);
        }
    }
    if pairs == 0 {
        return None;
    }
    let brevity = if cand_len == 0 {
        0.0
    } else if cand_len >= ref_len {
        1.0
    } else {
        (1.0 - ref_len as f64 / cand_len as f64).exp()
    };
    let mut scores = [0.0; 4];
    let mut log_sum = 0.0;
    let mut zero = false;
    for n in 1..=4 {
        let (m, t) = (matches[n - 1], totals[n - 1]);
        if m == 0 || t == 0 {
            zero = true;
        } else {
            log_sum += (m as f64 / t as f64).ln();
        }
        scores[n - 1] = if zero {
            0.0
        } else {
            brevity * (log_sum / n as f64).exp()
        };
    }
    Some(Bleu { scores })
}

/// Length of the longest common subsequence of two word lists.
pub fn lcs_len(a: &[String], b: &[String]) -> usize {
    let mut row = vec![0usize; b.len() + 1];
    for x in a {
        let mut diagonal = 0;
        for (j, y) in b.iter().enumerate() {
            let above = row[j + 1];
            row[j + 1] = if x == y {
                diagonal + 1
            } else {
                above.max(row[j])
            };
            diagonal = above;
        }
    }
    row[b.len()]
}

/// The beta of pycocoevalcap's ROUGE-L (recall weighted 1.2 times precision).
pub const ROUGE_BETA: f64 = 1.2;

/// Sentence ROUGE-L against several references, as pycocoevalcap computes it: the best LCS
/// precision and the best LCS recall over the references, combined as
/// F = (1 + b^2) P R / (R + b^2 P) with b = [`ROUGE_BETA`]. 0 for an empty candidate.
pub fn rouge_l(candidate: &[String], references: &[Vec<String>]) -> f64 {
    if candidate.is_empty() {
        return 0.0;
    }
    let (mut precision, mut recall) = (0.0f64, 0.0f64);
    for r in references.iter().filter(|r| !r.is_empty()) {
        let lcs = lcs_len(candidate, r) as f64;
        precision = precision.max(lcs / candidate.len() as f64);
        recall = recall.max(lcs / r.len() as f64);
    }
    if precision == 0.0 || recall == 0.0 {
        return 0.0;
    }
    let b2 = ROUGE_BETA * ROUGE_BETA;
    (1.0 + b2) * precision * recall / (recall + b2 * precision)
}

/// Mean sentence ROUGE-L over a corpus (`None` when empty).
pub fn corpus_rouge_l(candidates: &[Vec<String>], references: &[Vec<Vec<String>>]) -> Option<f64> {
    let scores: Vec<f64> = candidates
        .iter()
        .zip(references)
        .map(|(c, r)| rouge_l(c, r))
        .collect();
    mean(&scores)
}

pub fn mean(values: &[f64]) -> Option<f64> {
    (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
}

/// Euclidean distance; `None` for vectors of different lengths.
pub fn distance(a: &[f64], b: &[f64]) -> Option<f64> {
    (a.len() == b.len()).then(|| {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y) * (x - y))
            .sum::<f64>()
            .sqrt()
    })
}

/// Diversity: the mean distance between pairs of feature vectors. When the set has at most
/// `pairs` distinct unordered pairs, all of them are used (exact); otherwise `pairs` pairs of
/// two different members are drawn uniformly with a generator seeded by `seed` (HumanML3D
/// draws 300). `None` with fewer than two vectors or vectors of different lengths.
pub fn diversity(features: &[Vec<f64>], pairs: usize, seed: u64) -> Option<f64> {
    let n = features.len();
    if n < 2 || pairs == 0 {
        return None;
    }
    let all = n * (n - 1) / 2;
    let mut distances = Vec::with_capacity(all.min(pairs));
    if all <= pairs {
        for i in 0..n {
            for j in i + 1..n {
                distances.push(distance(&features[i], &features[j])?);
            }
        }
    } else {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for _ in 0..pairs {
            let i = rng.random_range(0..n);
            let j = (i + rng.random_range(1..n)) % n;
            distances.push(distance(&features[i], &features[j])?);
        }
    }
    mean(&distances)
}

/// Multimodality: for each prompt's samples, the mean distance over disjoint consecutive
/// pairs (0, 1), (2, 3), ... (the paper's 20 samples forming 10 pairs), then the mean over
/// prompts. Prompts with fewer than two samples are skipped; `None` when none remains.
pub fn mmod(groups: &[Vec<Vec<f64>>]) -> Option<f64> {
    let mut per_prompt = Vec::with_capacity(groups.len());
    for group in groups.iter().filter(|g| g.len() >= 2) {
        let distances: Vec<f64> = group
            .chunks_exact(2)
            .map(|pair| distance(&pair[0], &pair[1]))
            .collect::<Option<_>>()?;
        per_prompt.push(mean(&distances)?);
    }
    mean(&per_prompt)
}

/// Per-dimension standardisation fitted on reference (real) data: `(x - mean) / std`, a
/// dimension without spread (std below 1e-9) only centred.
#[derive(Debug, Clone, PartialEq)]
pub struct Standardizer {
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
}

impl Standardizer {
    /// `None` without data or with vectors of different lengths.
    pub fn fit(data: &[Vec<f64>]) -> Option<Self> {
        let dim = data.first()?.len();
        if data.iter().any(|v| v.len() != dim) {
            return None;
        }
        let n = data.len() as f64;
        let mean: Vec<f64> = (0..dim)
            .map(|d| data.iter().map(|v| v[d]).sum::<f64>() / n)
            .collect();
        let std = (0..dim)
            .map(|d| {
                let var = data.iter().map(|v| (v[d] - mean[d]).powi(2)).sum::<f64>() / n;
                let s = var.sqrt();
                if s > 1e-9 {
                    s
                } else {
                    1.0
                }
            })
            .collect();
        Some(Self { mean, std })
    }

    pub fn apply(&self, v: &[f64]) -> Vec<f64> {
        v.iter()
            .zip(self.mean.iter().zip(&self.std))
            .map(|(x, (m, s))| (x - m) / s)
            .collect()
    }
}

/// A dense square matrix, row-major.
pub type Matrix = Vec<Vec<f64>>;

/// Mean and unbiased covariance (divided by n - 1, as `numpy.cov`) of a set of vectors.
/// `None` with fewer than two vectors, vectors of different lengths or non-finite values.
pub fn mean_and_covariance(data: &[Vec<f64>]) -> Option<(Vec<f64>, Matrix)> {
    let n = data.len();
    let dim = data.first()?.len();
    if n < 2
        || data
            .iter()
            .any(|v| v.len() != dim || v.iter().any(|x| !x.is_finite()))
    {
        return None;
    }
    let mu: Vec<f64> = (0..dim)
        .map(|d| data.iter().map(|v| v[d]).sum::<f64>() / n as f64)
        .collect();
    let mut cov = vec![vec![0.0; dim]; dim];
    for v in data {
        let centred: Vec<f64> = v.iter().zip(&mu).map(|(x, m)| x - m).collect();
        for (row, di) in cov.iter_mut().zip(&centred) {
            for (c, dj) in row.iter_mut().zip(&centred) {
                *c += di * dj;
            }
        }
    }
    let denominator = (n - 1) as f64;
    for c in cov.iter_mut().flatten() {
        *c /= denominator;
    }
    Some((mu, cov))
}

/// Eigen-decomposition of a symmetric matrix by cyclic Jacobi rotations (f64): the
/// eigenvalues and the matrix whose columns are the matching unit eigenvectors.
pub fn symmetric_eigen(matrix: &Matrix) -> (Vec<f64>, Matrix) {
    let n = matrix.len();
    let mut a: Matrix = matrix.clone();
    let mut v: Matrix = (0..n)
        .map(|i| (0..n).map(|j| f64::from(u8::from(i == j))).collect())
        .collect();
    let scale: f64 = a.iter().flatten().map(|x| x * x).sum::<f64>().sqrt();
    for _sweep in 0..100 {
        let off: f64 = (0..n)
            .flat_map(|i| (0..n).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| a[i][j] * a[i][j])
            .sum::<f64>()
            .sqrt();
        if off <= 1e-15 * scale.max(f64::MIN_POSITIVE) {
            break;
        }
        for p in 0..n {
            for q in p + 1..n {
                let apq = a[p][q];
                if apq.abs() <= f64::MIN_POSITIVE {
                    continue;
                }
                let theta = (a[q][q] - a[p][p]) / (2.0 * apq);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for row in a.iter_mut() {
                    let (akp, akq) = (row[p], row[q]);
                    row[p] = c * akp - s * akq;
                    row[q] = s * akp + c * akq;
                }
                let (low, high) = a.split_at_mut(q);
                for (x, y) in low[p].iter_mut().zip(high[0].iter_mut()) {
                    let (apk, aqk) = (*x, *y);
                    *x = c * apk - s * aqk;
                    *y = s * apk + c * aqk;
                }
                for row in v.iter_mut() {
                    let (vkp, vkq) = (row[p], row[q]);
                    row[p] = c * vkp - s * vkq;
                    row[q] = s * vkp + c * vkq;
                }
            }
        }
    }
    ((0..n).map(|i| a[i][i]).collect(), v)
}

/// The symmetric square root of a symmetric positive semi-definite matrix (eigenvalues that
/// rounding made slightly negative count as 0).
pub fn sqrt_psd(matrix: &Matrix) -> Matrix {
    let n = matrix.len();
    let (values, vectors) = symmetric_eigen(matrix);
    let roots: Vec<f64> = values.iter().map(|&l| l.max(0.0).sqrt()).collect();
    let mut out = vec![vec![0.0; n]; n];
    for i in 0..n {
        for j in 0..n {
            out[i][j] = (0..n)
                .map(|k| vectors[i][k] * roots[k] * vectors[j][k])
                .sum();
        }
    }
    out
}

fn matmul(a: &Matrix, b: &Matrix) -> Matrix {
    let n = a.len();
    let m = b.first().map_or(0, Vec::len);
    let mut out = vec![vec![0.0; m]; n];
    for i in 0..n {
        for (k, bk) in b.iter().enumerate() {
            let aik = a[i][k];
            if aik != 0.0 {
                for j in 0..m {
                    out[i][j] += aik * bk[j];
                }
            }
        }
    }
    out
}

/// Fréchet distance between N(mu1, s1) and N(mu2, s2):
/// |mu1 - mu2|^2 + tr(s1) + tr(s2) - 2 tr((s1 s2)^(1/2)), where the last trace is computed as
/// tr((s1^(1/2) s2 s1^(1/2))^(1/2)) — the same value, from symmetric PSD matrices only.
/// `None` for mismatched shapes.
pub fn frechet_distance(mu1: &[f64], s1: &Matrix, mu2: &[f64], s2: &Matrix) -> Option<f64> {
    let n = mu1.len();
    let square = |s: &Matrix| s.len() == n && s.iter().all(|r| r.len() == n);
    if mu2.len() != n || !square(s1) || !square(s2) {
        return None;
    }
    let diff: f64 = mu1.iter().zip(mu2).map(|(a, b)| (a - b) * (a - b)).sum();
    let trace = |s: &Matrix| (0..n).map(|i| s[i][i]).sum::<f64>();
    let root1 = sqrt_psd(s1);
    let product = matmul(&matmul(&root1, s2), &root1);
    // Symmetric in exact arithmetic; rounding is averaged away.
    let inner: Matrix = (0..n)
        .map(|i| {
            (0..n)
                .map(|j| 0.5 * (product[i][j] + product[j][i]))
                .collect()
        })
        .collect();
    let cross = trace(&sqrt_psd(&inner));
    Some((diff + trace(s1) + trace(s2) - 2.0 * cross).max(0.0))
}

/// FID between two sets of feature vectors (each needs at least two).
pub fn fid(generated: &[Vec<f64>], real: &[Vec<f64>]) -> Option<f64> {
    let (mu1, s1) = mean_and_covariance(generated)?;
    let (mu2, s2) = mean_and_covariance(real)?;
    frechet_distance(&mu1, &s1, &mu2, &s2)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn words(text: &str) -> Vec<String> {
        tokenize(text)
    }

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn tokenize_lowercases_and_strips_punctuation() {
        assert_eq!(
            tokenize("Walk 1.5 meters, then TURN left."),
            ["walk", "1.5", "meters", "then", "turn", "left"]
        );
        assert!(tokenize(" , . ").is_empty());
    }

    #[test]
    fn bleu_of_identical_and_disjoint_sentences() {
        let s = words("the robot walks forward then turns left");
        let same = corpus_bleu(std::slice::from_ref(&s), &[vec![s.clone()]]).unwrap();
        for n in 1..=4 {
            assert!(close(same.at(n), 1.0, 1e-12));
        }
        let other = words("a person waves both hands slowly");
        let disjoint = corpus_bleu(&[other], &[vec![s]]).unwrap();
        assert_eq!(disjoint.scores, [0.0; 4]);
        assert!(corpus_bleu(&[], &[]).is_none());
        // An empty candidate scores 0 (brevity penalty 0).
        let empty = corpus_bleu(&[vec![]], &[vec![words("walk")]]).unwrap();
        assert_eq!(empty.scores, [0.0; 4]);
    }

    #[test]
    fn bleu_of_a_known_pair_with_brevity_penalty() {
        // Candidate "the cat sat on mat" (5 words) vs reference "the cat sat on the mat"
        // (6 words). Unigrams: 5/5; bigrams: the-cat, cat-sat, sat-on match, on-mat not: 3/4;
        // trigrams: the-cat-sat, cat-sat-on: 2/3; 4-grams: the-cat-sat-on: 1/2.
        // BP = exp(1 - 6/5).
        let cand = words("the cat sat on mat");
        let refs = vec![words("the cat sat on the mat")];
        let b = corpus_bleu(&[cand], &[refs]).unwrap();
        let bp = (1.0f64 - 6.0 / 5.0).exp();
        assert!(close(b.at(1), bp, 1e-12));
        let p = [1.0f64, 0.75, 2.0 / 3.0, 0.5];
        let b4 = bp * (p.iter().map(|x| x.ln()).sum::<f64>() / 4.0).exp();
        assert!(close(b.at(4), b4, 1e-12), "{} vs {b4}", b.at(4));
        let b2 = bp * ((p[0].ln() + p[1].ln()) / 2.0).exp();
        assert!(close(b.at(2), b2, 1e-12));
    }

    #[test]
    fn bleu_clips_counts_and_uses_the_closest_reference_length() {
        // "the the the the" vs "the cat": clipped unigram matches 1 of 4; no bigram matches.
        let b = corpus_bleu(&[words("the the the the")], &[vec![words("the cat")]]).unwrap();
        assert!(close(b.at(1), 0.25, 1e-12));
        assert_eq!(b.at(4), 0.0);
        // Two references of lengths 3 and 7 for a 6-word candidate: r = 7 (|6-7| < |6-3|).
        let cand = words("a b c d e f");
        let refs = vec![words("a b c"), words("a b c d e f g")];
        let b = corpus_bleu(&[cand], &[refs]).unwrap();
        assert!(close(b.at(1), (1.0f64 - 7.0 / 6.0).exp(), 1e-12));
    }

    #[test]
    fn rouge_l_of_known_sentences() {
        let s = words("walk forward then turn left");
        assert!(close(rouge_l(&s, std::slice::from_ref(&s)), 1.0, 1e-12));
        assert_eq!(rouge_l(&s, &[words("a person jumps")]), 0.0);
        assert_eq!(rouge_l(&[], std::slice::from_ref(&s)), 0.0);
        // LCS("walk forward turn left", "walk forward then turn left") = 4: P = 1, R = 0.8.
        let c = words("walk forward turn left");
        let (p, r) = (1.0, 0.8);
        let f = (1.0 + 1.44) * p * r / (r + 1.44 * p);
        assert!(close(rouge_l(&c, std::slice::from_ref(&s)), f, 1e-12));
        // Best precision and best recall are taken over references separately.
        let refs = vec![
            words("walk forward turn left now please"),
            words("walk left"),
        ];
        // ref 1: lcs 4 -> P 1, R 4/6; ref 2: lcs 2 -> P 0.5, R 1.
        let (p, r) = (1.0, 1.0);
        let f = (1.0 + 1.44) * p * r / (r + 1.44 * p);
        assert!(close(rouge_l(&c, &refs), f, 1e-12));
        assert_eq!(lcs_len(&words("a b c d"), &words("b d a c")), 2);
    }

    #[test]
    fn diversity_and_mmod_of_simple_sets() {
        let pts = vec![vec![0.0, 0.0], vec![3.0, 4.0], vec![0.0, 4.0]];
        // All three pairs: 5, 3, 4.
        assert!(close(diversity(&pts, 300, 0).unwrap(), 4.0, 1e-12));
        assert!(diversity(&pts[..1], 300, 0).is_none());
        // Sampled pairs of two identical points are all 0.
        let same = vec![vec![1.0, 2.0]; 50];
        assert_eq!(diversity(&same, 10, 3).unwrap(), 0.0);
        // Sampled pairs never pair a point with itself: two far clusters of one point each,
        // repeated, so every sampled distance is 0 or 10.
        let two: Vec<Vec<f64>> = (0..40).map(|i| vec![f64::from(i % 2) * 10.0]).collect();
        let d = diversity(&two, 100, 1).unwrap();
        assert!(d > 0.0 && d < 10.0);
        // MMod: pairs (0,1), (2,3): distances 1 and 3 -> 2; the odd sample is unused.
        let group = vec![vec![0.0], vec![1.0], vec![0.0], vec![3.0], vec![100.0]];
        let other = vec![vec![0.0], vec![4.0]];
        assert!(close(
            mmod(std::slice::from_ref(&group)).unwrap(),
            2.0,
            1e-12
        ));
        assert!(close(mmod(&[group, other, vec![]]).unwrap(), 3.0, 1e-12));
        assert!(mmod(&[vec![vec![1.0]]]).is_none());
    }

    #[test]
    fn eigen_and_square_root_of_a_known_matrix() {
        let m = vec![vec![2.0, 1.0], vec![1.0, 2.0]];
        let (mut values, _) = symmetric_eigen(&m);
        values.sort_by(f64::total_cmp);
        assert!(close(values[0], 1.0, 1e-12) && close(values[1], 3.0, 1e-12));
        let root = sqrt_psd(&m);
        let back = matmul(&root, &root);
        for i in 0..2 {
            for j in 0..2 {
                assert!(close(back[i][j], m[i][j], 1e-12));
            }
        }
    }

    #[test]
    fn frechet_distance_of_known_gaussians() {
        let mu = vec![1.0, 2.0, 3.0];
        let s = vec![
            vec![2.0, 0.5, 0.0],
            vec![0.5, 1.0, 0.2],
            vec![0.0, 0.2, 3.0],
        ];
        assert!(frechet_distance(&mu, &s, &mu, &s).unwrap() < 1e-9);
        // Diagonal covariances: sum of (sqrt a - sqrt b)^2 plus the squared mean shift.
        let a = vec![vec![4.0, 0.0], vec![0.0, 1.0]];
        let b = vec![vec![1.0, 0.0], vec![0.0, 9.0]];
        let d = frechet_distance(&[0.0, 0.0], &a, &[3.0, 4.0], &b).unwrap();
        assert!(close(d, 25.0 + 1.0 + 4.0, 1e-9), "{d}");
        assert!(frechet_distance(&[0.0], &a, &[0.0, 0.0], &b).is_none());
    }

    #[test]
    fn fid_of_sampled_gaussians() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut gaussian = |shift: f64| -> Vec<Vec<f64>> {
            (0..4000)
                .map(|_| {
                    (0..3)
                        .map(|_| {
                            // Box-Muller.
                            let (u, v): (f64, f64) = (rng.random(), rng.random());
                            shift
                                + (-2.0 * (1.0 - u).ln()).sqrt() * (std::f64::consts::TAU * v).cos()
                        })
                        .collect()
                })
                .collect()
        };
        let (a, b) = (gaussian(0.0), gaussian(0.0));
        let same = fid(&a, &b).unwrap();
        assert!(same < 0.02, "{same}");
        let shifted = gaussian(1.0);
        // |delta mu|^2 = 3 for a shift of 1 in each of 3 dimensions.
        let d = fid(&a, &shifted).unwrap();
        assert!(close(d, 3.0, 0.15), "{d}");
        assert!(fid(&a[..1], &b).is_none());
        assert!(fid(&[vec![f64::NAN], vec![0.0]], &[vec![0.0], vec![1.0]]).is_none());
    }

    #[test]
    fn standardizer_centres_and_scales() {
        let data = vec![vec![1.0, 5.0], vec![3.0, 5.0]];
        let s = Standardizer::fit(&data).unwrap();
        assert_eq!(s.apply(&[3.0, 6.0]), vec![1.0, 1.0]);
        assert!(Standardizer::fit(&[]).is_none());
    }
}
