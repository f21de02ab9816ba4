//! Text → AST with the pest grammar in `grammar/cg.pest`.

use pest::iterators::Pair;
use pest::Parser as _;

use super::ast::*;
use super::Span;

/// Most operands in one `+`/`*` chain, `-` prefixes or postfix suffixes on one term. Keeps the
/// AST shallow enough that walking it cannot exhaust the stack.
const MAX_CHAIN: usize = 64;

#[derive(pest_derive::Parser)]
#[grammar = "../grammar/cg.pest"]
struct CgParser;

/// A syntax error: where parsing stopped and what would have been accepted there.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{message}")]
pub struct SyntaxError {
    pub message: String,
    pub span: Span,
    /// Human names of the tokens accepted at `span` (empty when the error is not about tokens).
    pub expected: Vec<String>,
}

/// The grammar's `reserved` words.
const RESERVED: [&str; 10] = [
    "problem",
    "scene",
    "robot",
    "mobile",
    "var",
    "constraint",
    "sample",
    "given",
    "image",
    "at",
];

/// Most syntax errors reported for one file.
const MAX_ERRORS: usize = 10;

/// Words that start a declaration at the beginning of a line; used to resume after an error.
const ITEM_KEYWORDS: [&str; 12] = [
    "problem",
    "scene",
    "robot",
    "mobile",
    "table",
    "object",
    "region",
    "obstacles",
    "base_area",
    "var",
    "constraint",
    "sample",
];

/// Parses a whole `.cg` source. On failure, reports the first error of each broken
/// declaration (resuming at the next line that starts a declaration), in source order.
pub fn parse(source: &str) -> Result<File, Vec<SyntaxError>> {
    pest::set_error_detail(true);
    let first = match parse_once(source) {
        Ok(file) => return Ok(file),
        Err(e) => e,
    };
    let mut errors = vec![first];
    // Blank out the broken declaration (byte for byte, so spans stay valid) and try again.
    let mut text = source.as_bytes().to_vec();
    while errors.len() < MAX_ERRORS {
        let last = errors.last().expect("at least one error");
        let Some((a, b)) = declaration_around(&text, last.span.start) else {
            break;
        };
        for byte in &mut text[a..b] {
            if *byte != b'\n' {
                *byte = b' ';
            }
        }
        let Ok(blanked) = std::str::from_utf8(&text) else {
            break;
        };
        match parse_once(blanked) {
            Ok(_) => break,
            Err(e) if e.span.start <= last.span.start => break,
            Err(e) => errors.push(e),
        }
    }
    Err(errors)
}

/// The byte range from the start of the declaration line at or before `at` to the next line
/// that starts a declaration (or the end).
fn declaration_around(text: &[u8], at: usize) -> Option<(usize, usize)> {
    let at = at.min(text.len());
    let mut line_starts = vec![0];
    line_starts.extend(
        text.iter()
            .enumerate()
            .filter(|(_, b)| **b == b'\n')
            .map(|(i, _)| i + 1),
    );
    let starts_item = |start: usize| {
        let rest = &text[start..];
        let trimmed: Vec<u8> = rest
            .iter()
            .copied()
            .skip_while(|b| *b == b' ' || *b == b'\t')
            .take(12)
            .collect();
        ITEM_KEYWORDS.iter().any(|k| {
            trimmed.starts_with(k.as_bytes())
                && trimmed
                    .get(k.len())
                    .is_none_or(|c| !(c.is_ascii_alphanumeric() || *c == b'_'))
        })
    };
    let line = line_starts.partition_point(|&s| s <= at).saturating_sub(1);
    let blank_before = text[line_starts[line]..at]
        .iter()
        .all(|b| b.is_ascii_whitespace());
    if line > 0 && blank_before && starts_item(line_starts[line]) {
        // The error is the first word of a declaration: the one before it is unfinished.
        let end = line_starts[line];
        let begin = (0..line)
            .rev()
            .map(|l| line_starts[l])
            .find(|&s| starts_item(s))?;
        return Some((begin, end));
    }
    let begin = (0..=line)
        .rev()
        .map(|l| line_starts[l])
        .find(|&s| starts_item(s))
        .unwrap_or(line_starts[line]);
    let end = line_starts[line + 1..]
        .iter()
        .copied()
        .find(|&s| starts_item(s))
        .unwrap_or(text.len());
    (end > begin).then_some((begin, end))
}

fn parse_once(source: &str) -> Result<File, SyntaxError> {
    let mut pairs = CgParser::parse(Rule::file, source).map_err(|e| from_pest(source, e))?;
    let file = pairs.next().expect("the file rule always yields one pair");
    let mut items = Vec::new();
    for pair in file.into_inner() {
        if pair.as_rule() != Rule::EOI {
            items.push(item(pair)?);
        }
    }
    Ok(File { items })
}

fn from_pest(source: &str, e: pest::error::Error<Rule>) -> SyntaxError {
    let (mut start, mut end) = match e.location {
        pest::error::InputLocation::Pos(p) => (p, p),
        pest::error::InputLocation::Span((a, b)) => (a, b),
    };
    let mut expected = Vec::new();
    fn push(expected: &mut Vec<String>, name: String) {
        if !expected.contains(&name) {
            expected.push(name);
        }
    }
    let classic = |expected: &mut Vec<String>| {
        if let pest::error::ErrorVariant::ParsingError { positives, .. } = &e.variant {
            for r in positives {
                push(expected, rule_name(*r).to_string());
            }
        }
    };
    match e.parse_attempts() {
        // With error detail on, pest knows the farthest position reached and the literal
        // tokens tried there, which is what the writer wants to see.
        Some(attempts) if attempts.max_position >= start => {
            if let Some(word) = keyword_ending_at(source, attempts.max_position) {
                // The farthest attempt is the keyword check inside `ident`: the error is the
                // keyword itself, found where a name or expression was expected.
                if word == start {
                    classic(&mut expected);
                }
                start = word;
                end = attempts.max_position;
            } else {
                start = attempts.max_position;
                end = start;
                for stack in attempts.call_stacks() {
                    if let Some(name) = stack.deepest.get_rule().and_then(|r| token_rule_name(*r)) {
                        push(&mut expected, name.to_string());
                    }
                }
                for token in attempts.expected_tokens() {
                    let token = token.to_string();
                    // Whitespace and comments are always allowed; ranges and built-ins are
                    // covered by the rule names above.
                    let expression = expected.iter().any(|e| e == "an expression");
                    let noise = token.trim().is_empty()
                        || token == "//"
                        || token == "_"
                        || token.contains("..")
                        || token == "BUILTIN_RULE"
                        || (expression && matches!(token.as_str(), "(" | "-" | "+" | "["));
                    if !noise {
                        push(&mut expected, format!("`{token}`"));
                    }
                }
            }
        }
        _ => classic(&mut expected),
    }
    let start = start.min(source.len());
    // Point at the offending character rather than at a zero-width gap.
    let end = if end > start {
        end.min(source.len())
    } else {
        source[start..]
            .char_indices()
            .nth(1)
            .map_or(source.len(), |(i, _)| start + i)
    };
    let found = match source[start..].chars().next() {
        None => "end of file".to_string(),
        Some(c) if c.is_whitespace() => "whitespace".to_string(),
        Some(_) => {
            let tok: String = source[start..]
                .chars()
                .take_while(|c| !c.is_whitespace())
                .take(20)
                .collect();
            format!("`{tok}`")
        }
    };
    let message = if expected.is_empty() {
        format!("unexpected {found}")
    } else {
        format!("expected {}, found {found}", join_alternatives(&expected))
    };
    SyntaxError {
        message,
        span: Span::new(start, end),
        expected,
    }
}

/// Start of a reserved word that ends exactly at `end`, if there is one.
fn keyword_ending_at(source: &str, end: usize) -> Option<usize> {
    let before = source.get(..end)?;
    let word_start = before
        .rfind(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
        .map_or(0, |i| i + 1);
    let word = &before[word_start..];
    RESERVED.contains(&word).then_some(word_start)
}

/// "a", "a or b", "a, b or c".
fn join_alternatives(items: &[String]) -> String {
    match items {
        [] => String::new(),
        [one] => one.clone(),
        [init @ .., last] => format!("{} or {last}", init.join(", ")),
    }
}

fn rule_name(rule: Rule) -> &'static str {
    match rule {
        Rule::EOI => "end of file",
        Rule::ident => "a name",
        Rule::int => "an integer",
        Rule::number | Rule::quantity => "a number",
        Rule::string | Rule::string_text => "a string in double quotes",
        Rule::unit => "a unit (m, cm, mm, deg, rad)",
        Rule::kw_problem | Rule::problem_decl => "`problem`",
        Rule::kw_scene | Rule::scene_decl => "`scene`",
        Rule::kw_mobile => "`mobile`",
        Rule::kw_robot | Rule::robot_decl => "`robot`",
        Rule::kw_frame | Rule::frame_decl => "`frame`",
        Rule::kw_var | Rule::var_decl => "`var`",
        Rule::kw_constraint | Rule::constraint_decl => "`constraint`",
        Rule::kw_sample | Rule::sample_decl => "`sample`",
        Rule::kw_given | Rule::given => "`given`",
        Rule::kw_image | Rule::image => "`image`",
        Rule::kw_at => "`at`",
        Rule::entity_kind | Rule::entity_decl => {
            "an entity kind (table, object, region, obstacles, base_area)"
        }
        Rule::robot_body => "`{`",
        Rule::type_expr => "a type (SE3, SE2, R<n>, joints(robot))",
        Rule::type_size => "`<`",
        Rule::type_robot => "`(`",
        Rule::cmp => "a comparison (==, <=, >=)",
        Rule::names => "a name or a parenthesized list of names",
        Rule::channels => "an image channel or a parenthesized list of channels",
        Rule::channel => "an image channel (depth, start, goal, obstacles)",
        Rule::ident_list => "a list of names",
        Rule::channel_placed | Rule::channel_arg => "a name, or an object `at` a pose variable",
        Rule::expr | Rule::term | Rule::unary | Rule::postfix | Rule::named_arg | Rule::placed => {
            "an expression"
        }
        Rule::vector => "`[`",
        Rule::member => "`.`",
        Rule::index => "`[`",
        Rule::call => "`(`",
        Rule::add_op => "`+` or `-`",
        Rule::mul_op => "`*` or `/`",
        Rule::neg => "`-`",
        Rule::plus => "`+`",
        Rule::item => {
            "a declaration (problem, scene, robot, an entity kind, var, constraint, sample)"
        }
        Rule::arg | Rule::primary => "an expression",
        Rule::suffix => "`.`, `[` or `(`",
        Rule::file | Rule::WHITESPACE | Rule::COMMENT | Rule::ident_char => "a declaration",
        Rule::reserved => "a name that is not a keyword",
    }
}

/// Names of the rules that stand for a token class; container rules (whose own tokens are
/// listed literally) give `None`.
fn token_rule_name(rule: Rule) -> Option<&'static str> {
    match rule {
        Rule::ident
        | Rule::int
        | Rule::number
        | Rule::quantity
        | Rule::string
        | Rule::unit
        | Rule::entity_kind
        | Rule::type_expr
        | Rule::cmp
        | Rule::expr
        | Rule::term
        | Rule::unary
        | Rule::postfix
        | Rule::EOI => Some(rule_name(rule)),
        r if format!("{r:?}").starts_with("kw_") => Some(rule_name(rule)),
        _ => None,
    }
}

fn span_of(pair: &Pair<Rule>) -> Span {
    let s = pair.as_span();
    Span::new(s.start(), s.end())
}

fn ident(pair: Pair<Rule>) -> Ident {
    Ident {
        name: pair.as_str().to_string(),
        span: span_of(&pair),
    }
}

fn string(pair: Pair<Rule>) -> StringLit {
    let span = span_of(&pair);
    let text = pair.into_inner().next().map_or("", |p| p.as_str());
    StringLit {
        value: text.to_string(),
        span,
    }
}

fn ident_list(pair: Pair<Rule>) -> Vec<Ident> {
    pair.into_inner()
        .filter(|p| p.as_rule() == Rule::ident)
        .map(ident)
        .collect()
}

fn number_error(span: Span, what: &str) -> SyntaxError {
    SyntaxError {
        message: format!("{what} is out of range"),
        span,
        expected: Vec::new(),
    }
}

fn int(pair: Pair<Rule>) -> Result<u64, SyntaxError> {
    pair.as_str()
        .parse()
        .map_err(|_| number_error(span_of(&pair), "integer"))
}

fn index_int(pair: Pair<Rule>) -> Result<usize, SyntaxError> {
    let span = span_of(&pair);
    let v = int(pair)?;
    usize::try_from(v).map_err(|_| number_error(span, "index"))
}

fn item(pair: Pair<Rule>) -> Result<Item, SyntaxError> {
    let span = span_of(&pair);
    let rule = pair.as_rule();
    let mut inner = pair.into_inner().filter(|p| {
        !matches!(
            p.as_rule(),
            Rule::kw_problem
                | Rule::kw_scene
                | Rule::kw_robot
                | Rule::kw_var
                | Rule::kw_constraint
                | Rule::kw_sample
        )
    });
    let mut next = || inner.next().expect("grammar guarantees this child");
    Ok(match rule {
        Rule::problem_decl => Item::Problem(ident(next())),
        Rule::scene_decl => Item::Scene(string(next())),
        Rule::robot_decl => {
            let mut first = next();
            let mobile = first.as_rule() == Rule::kw_mobile;
            if mobile {
                first = next();
            }
            let name = ident(first);
            let urdf = string(next());
            let mut frames = Vec::new();
            if let Some(body) = inner.next() {
                for f in body.into_inner() {
                    let mut fi = f.into_inner().skip(1);
                    let alias = ident(fi.next().expect("frame alias"));
                    let link = string(fi.next().expect("frame link"));
                    frames.push((alias, link));
                }
            }
            Item::Robot(RobotItem {
                name,
                mobile,
                urdf,
                frames,
                span,
            })
        }
        Rule::entity_decl => {
            let kind = ident(next());
            let names = ident_list(next());
            Item::Entity { kind, names }
        }
        Rule::var_decl => {
            let names = ident_list(next());
            let ty = type_expr(next())?;
            Item::Var { names, ty }
        }
        Rule::constraint_decl => {
            let name = ident(next());
            let lhs = expr(next())?;
            let cmp = match inner.next() {
                Some(op) => {
                    let op_span = span_of(&op);
                    let op = match op.as_str() {
                        "==" => CmpOp::Eq,
                        "<=" => CmpOp::Le,
                        _ => CmpOp::Ge,
                    };
                    let rhs = expr(inner.next().expect("comparison right side"))?;
                    Some((op, op_span, rhs))
                }
                None => None,
            };
            Item::Constraint {
                name,
                body: ConstraintBody { lhs, cmp },
                span,
            }
        }
        Rule::sample_decl => {
            let outputs = names(next());
            let mut given = Vec::new();
            let mut channels = Vec::new();
            for p in inner {
                let is_given = p.as_rule() == Rule::given;
                let list = p.into_inner().nth(1).expect("list after keyword");
                if is_given {
                    given = names(list);
                } else {
                    channels = list.into_inner().map(channel_ref).collect();
                }
            }
            Item::Sample {
                outputs,
                given,
                channels,
                span,
            }
        }
        other => unreachable!("not an item rule: {other:?}"),
    })
}

fn channel_ref(pair: Pair<Rule>) -> ChannelRef {
    let mut inner = pair.into_inner();
    let name = ident(inner.next().expect("channel name"));
    let mut entities = Vec::new();
    let mut placed = Vec::new();
    for arg in inner {
        if arg.as_rule() == Rule::channel_placed {
            let mut parts = arg.into_inner();
            let object = ident(parts.next().expect("placed object"));
            let var = ident(parts.nth(1).expect("pose variable after `at`"));
            placed.push((object, var));
        } else {
            entities.push(ident(arg));
        }
    }
    ChannelRef {
        name,
        entities,
        placed,
    }
}

fn names(pair: Pair<Rule>) -> Vec<Ident> {
    pair.into_inner().map(ident).collect()
}

fn type_expr(pair: Pair<Rule>) -> Result<TypeExpr, SyntaxError> {
    let span = span_of(&pair);
    let mut inner = pair.into_inner();
    let name = ident(inner.next().expect("type name"));
    let mut size = None;
    let mut robot = None;
    for p in inner {
        match p.as_rule() {
            Rule::type_size => {
                let n = p.into_inner().next().expect("size");
                let s = span_of(&n);
                size = Some((int(n)?, s));
            }
            _ => robot = Some(ident(p.into_inner().next().expect("robot name"))),
        }
    }
    Ok(TypeExpr {
        name,
        size,
        robot,
        span,
    })
}

fn too_long(pair: &Pair<Rule>) -> Result<(), SyntaxError> {
    if pair.clone().into_inner().count() > 2 * MAX_CHAIN {
        return Err(SyntaxError {
            message: format!("expression too long: more than {MAX_CHAIN} operators in a row"),
            span: span_of(pair),
            expected: Vec::new(),
        });
    }
    Ok(())
}

fn expr(pair: Pair<Rule>) -> Result<Expr, SyntaxError> {
    if matches!(
        pair.as_rule(),
        Rule::expr | Rule::term | Rule::unary | Rule::postfix
    ) {
        too_long(&pair)?;
    }
    match pair.as_rule() {
        Rule::expr | Rule::term => {
            let mut inner = pair.into_inner();
            let mut acc = expr(inner.next().expect("first operand"))?;
            while let Some(op) = inner.next() {
                let op = match op.as_str() {
                    "+" => BinOp::Add,
                    "-" => BinOp::Sub,
                    "*" => BinOp::Mul,
                    _ => BinOp::Div,
                };
                let b = expr(inner.next().expect("second operand"))?;
                let span = acc.span.join(b.span);
                acc = Expr {
                    kind: ExprKind::Binary {
                        op,
                        a: Box::new(acc),
                        b: Box::new(b),
                    },
                    span,
                };
            }
            Ok(acc)
        }
        Rule::unary => {
            let span = span_of(&pair);
            let parts: Vec<Pair<Rule>> = pair.into_inner().collect();
            let (negs, rest) = parts.split_at(parts.len() - 1);
            let mut e = expr(rest[0].clone())?;
            for n in negs.iter().rev().filter(|n| n.as_rule() == Rule::neg) {
                let s = Span::new(span_of(n).start, span.end);
                e = Expr {
                    kind: ExprKind::Neg(Box::new(e)),
                    span: s,
                };
            }
            // an ignored `+` still belongs to what the expression covers
            e.span.start = span.start;
            Ok(e)
        }
        Rule::postfix => {
            let mut inner = pair.into_inner();
            let mut e = expr(inner.next().expect("primary"))?;
            for suffix in inner {
                let span = Span::new(e.span.start, span_of(&suffix).end);
                let kind = match suffix.as_rule() {
                    Rule::member => ExprKind::Member {
                        base: Box::new(e),
                        field: ident(suffix.into_inner().next().expect("field")),
                    },
                    Rule::index => {
                        let mut ints = suffix.into_inner();
                        let start = index_int(ints.next().expect("index"))?;
                        let end = ints.next().map(index_int).transpose()?;
                        ExprKind::Index {
                            base: Box::new(e),
                            start,
                            end,
                        }
                    }
                    _ => {
                        let args = suffix.into_inner().map(arg).collect::<Result<_, _>>()?;
                        ExprKind::Call {
                            callee: Box::new(e),
                            args,
                        }
                    }
                };
                e = Expr { kind, span };
            }
            Ok(e)
        }
        Rule::quantity => {
            let span = span_of(&pair);
            let mut inner = pair.into_inner();
            let num = inner.next().expect("number");
            let raw: f64 = num
                .as_str()
                .parse()
                .map_err(|_| number_error(span, "number"))?;
            let unit = inner.next().map(|u| match u.as_str() {
                "m" => Unit::Metre,
                "cm" => Unit::Centimetre,
                "mm" => Unit::Millimetre,
                "deg" => Unit::Degree,
                _ => Unit::Radian,
            });
            let value = raw * unit.map_or(1.0, Unit::scale);
            if !value.is_finite() {
                return Err(number_error(span, "number"));
            }
            Ok(Expr {
                kind: ExprKind::Number { value, unit },
                span,
            })
        }
        Rule::vector => {
            let span = span_of(&pair);
            let items = pair.into_inner().map(expr).collect::<Result<_, _>>()?;
            Ok(Expr {
                kind: ExprKind::Vector(items),
                span,
            })
        }
        Rule::ident => {
            let id = ident(pair);
            Ok(Expr {
                kind: ExprKind::Name(id.name),
                span: id.span,
            })
        }
        other => unreachable!("not an expression rule: {other:?}"),
    }
}

fn arg(pair: Pair<Rule>) -> Result<Arg, SyntaxError> {
    let span = span_of(&pair);
    match pair.as_rule() {
        Rule::named_arg => {
            let mut inner = pair.into_inner();
            let name = ident(inner.next().expect("argument name"));
            let value = inner.next().expect("argument value");
            if value.as_rule() == Rule::placed {
                let mut placed = value.into_inner();
                let object = ident(placed.next().expect("object"));
                let value = Expr {
                    kind: ExprKind::Name(object.name),
                    span: object.span,
                };
                let at = Some(expr(placed.nth(1).expect("pose"))?);
                return Ok(Arg::Named { name, value, at });
            }
            Ok(Arg::Named {
                name,
                value: expr(value)?,
                at: None,
            })
        }
        Rule::placed => {
            let mut inner = pair.into_inner();
            let object = ident(inner.next().expect("object"));
            let pose = expr(inner.nth(1).expect("pose"))?;
            Ok(Arg::Placed { object, pose, span })
        }
        _ => Ok(Arg::Positional(expr(pair)?)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_declarations_and_precedence() {
        let f = parse(
            "problem p // name\nscene \"s.yaml\"\nmobile robot left \"a.urdf\" { frame gripper = \"tcp\" }\n\
             object a, b\nvar x, y: R<3>\nconstraint c: -x[0] + 2 * x[1..3][0] <= 5 cm\n\
             sample (x, y) given () image (goal)",
        )
        .unwrap();
        assert_eq!(f.items.len(), 7);
        let Item::Robot(r) = &f.items[2] else {
            panic!()
        };
        assert!(r.mobile);
        assert_eq!(r.frames[0].1.value, "tcp");
        let Item::Constraint { body, .. } = &f.items[5] else {
            panic!()
        };
        let ExprKind::Binary { op, b, .. } = &body.lhs.kind else {
            panic!()
        };
        assert_eq!(*op, BinOp::Add);
        assert!(matches!(b.kind, ExprKind::Binary { op: BinOp::Mul, .. }));
        let (cmp, _, rhs) = body.cmp.as_ref().unwrap();
        assert_eq!(*cmp, CmpOp::Le);
        assert_eq!(
            rhs.kind,
            ExprKind::Number {
                value: 0.05,
                unit: Some(Unit::Centimetre)
            }
        );
        let Item::Sample {
            outputs,
            given,
            channels,
            ..
        } = &f.items[6]
        else {
            panic!()
        };
        assert_eq!((outputs.len(), given.len(), channels.len()), (2, 0, 1));
    }

    #[test]
    fn syntax_error_says_what_was_expected() {
        let e = parse("var x SE3").unwrap_err().remove(0);
        assert_eq!(e.span.start, 6);
        assert!(e.message.contains("expected"), "{}", e.message);
        assert!(e.message.contains("`SE3`"), "{}", e.message);
    }

    #[test]
    fn reports_one_error_per_broken_declaration() {
        let src = "var x SE3\nvar ok: SE3\nconstraint c: x ==\nsample x given (\n";
        let errors = parse(src).unwrap_err();
        let lines: Vec<usize> = errors
            .iter()
            .map(|e| src[..e.span.start].matches('\n').count() + 1)
            .collect();
        assert_eq!(lines, [1, 4, 5], "{errors:?}");
    }

    #[test]
    fn huge_numbers_are_errors_not_panics() {
        assert!(parse("constraint c: x[99999999999999999999999] == 1").is_err());
        assert!(parse("constraint c: x == 1e999").is_err());
    }
}
